# DeepSeek-VL (deepseek-ai/deepseek-vl-7b-chat, HF image-text-to-text conversion): no system role.
name: deepseek
system_role: false
max_images: 3
extra_instruction: "Answer with the JSON object only."
messages_hook: null
processor_kwargs: {}
trust_remote_code: true
