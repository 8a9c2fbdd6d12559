"""Evaluations: held-out success rates, success curves and (later) ROC curves."""
