"""Qwen2.5-VL model side of ccot: loading, LoRA wiring, processing/collation, the tiny offline model.

Heavy imports (torch, transformers, peft) happen inside the submodules; import what you need:

- ``ccot.model.loading``: ``load_for_inference``, ``load_model``, ``load_processor``, ``resolve_model_path``
- ``ccot.model.processing``: ``prompt_inputs``, ``encode_for_training``, ``count_tokens``, ``load_images``
- ``ccot.model.lora``: ``apply_lora``
- ``ccot.model.collate``: ``SFTCollator``
- ``ccot.model.tiny``: ``make_tiny_model``, ``build_tokenizer``, ``pretrain_language_model`` (the pre-trained
  tiny base of a dataset: ``ccot.train.tiny_base.ensure_tiny_base``)
"""

__all__ = ["collate", "loading", "lora", "processing", "tiny"]
