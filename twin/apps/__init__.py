"""Applications behind the CLI verbs (floor 6)."""
