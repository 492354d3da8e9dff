"""The PanoHair student Ψ over the teacher's tri-grid features."""
