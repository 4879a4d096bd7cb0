"""C-CoT labelling: windows, time to collision, the meta-action tree, the five-stage target."""
