"""Strands: roots on the scalp, growth along the orientation field, optimisation."""
