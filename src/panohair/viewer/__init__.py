"""Previews (PNG) and the web viewer."""
