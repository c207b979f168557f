"""Shared pieces: observation normalisation (and, later, episode buffers and natural-gradient tools)."""
