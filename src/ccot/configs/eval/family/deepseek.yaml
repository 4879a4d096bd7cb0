# DeepSeek-VL (deepseek-community/deepseek-vl-7b-chat, the transformers-native conversion of
# deepseek-ai/deepseek-vl-7b-chat): no system role.
name: deepseek
system_role: false
max_images: 3
extra_instruction: "Answer with the JSON object only."
messages_hook: null
processor_kwargs: {}
trust_remote_code: false   # transformers has DeepseekVL natively (deepseek-community checkpoints)
