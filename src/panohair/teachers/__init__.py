"""Teachers: generative head models that supervise the student (``synthetic`` is the default)."""
