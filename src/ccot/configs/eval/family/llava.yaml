# LLaVA-1.5 (llava-hf/llava-1.5-7b-hf): no system role in its template, trained on one image per
# prompt, so only the three most recent front images (t) are kept.
name: llava
system_role: false
max_images: 3
extra_instruction: "Answer with the JSON object only."
messages_hook: null
processor_kwargs: {}
trust_remote_code: false
