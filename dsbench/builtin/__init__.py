"""Core plugins, loaded through the same plugin manager as installed ones."""
