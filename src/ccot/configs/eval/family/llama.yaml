# Llama-3.2-Vision (meta-llama/Llama-3.2-11B-Vision-Instruct): one image per prompt in its
# template; keep the front image of the current time only (the last image of the prompt).
name: llama
system_role: true
max_images: 1
extra_instruction: "Answer with the JSON object only."
messages_hook: null
processor_kwargs: {}
trust_remote_code: false
