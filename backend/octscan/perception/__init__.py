"""Perception from images: markers, registration, OCT contact, board and path (Section VI)."""
