"""Pure analysis over the store's tidy frames (layout in `frames`): tables, variance, intervals."""
