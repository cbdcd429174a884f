"""Applications behind the CLI verbs."""
