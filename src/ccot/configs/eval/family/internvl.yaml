# InternVL-2.5 (OpenGVLab/InternVL2_5-8B, an HF image-text-to-text checkpoint such as the -MPO-hf
# conversions): multi-image prompts work; the current time's three images keep the context short.
name: internvl
system_role: true
max_images: 3
extra_instruction: "Answer with the JSON object only."
messages_hook: null
processor_kwargs: {}
trust_remote_code: false   # the -hf conversions load natively in transformers
