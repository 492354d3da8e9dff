"""Training the student Ψ by distillation from a teacher.

``losses`` holds the paper's loss terms (Eq. 4 and the supplement's L_tan and multi-view L_proj)
as pure functions over tensors, plus their weights and the density-loss schedule δ(t).
"""
