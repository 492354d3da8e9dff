"""Hair volume: scalp models (procedural, FLAME) and the closed hair volume."""
