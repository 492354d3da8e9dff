"""Teacher-side 2D supervision: Gabor orientation maps with confidence (and hair masks)."""
