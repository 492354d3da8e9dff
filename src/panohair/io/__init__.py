"""Reading and writing: checkpoints, meshes, strand formats, images. Every writer is atomic."""
