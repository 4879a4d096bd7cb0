"""Training: records -> examples (preflight), the LoRA recipe, the tiny base, merge."""
