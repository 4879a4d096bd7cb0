# Qwen2.5-VL (the default): the record's messages as they are, images through the trainer's
# ccot.model.processing.prompt_inputs with the run's min_pixels / max_pixels.
name: qwen
system_role: true
max_images: null
extra_instruction: ""
messages_hook: null          # "module:function(messages, record, variant) -> messages"
processor_kwargs: {}
trust_remote_code: false
