"""Inversion of a photo into a generative head model (`panohair invert`)."""
