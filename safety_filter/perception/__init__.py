"""Perception: from a noisy labelled scan to fitted obstacle ellipses and their conformal factors.

``denoise`` (ray minimum filter, scan fusion, depth points), ``clustering`` (labels for unlabelled
clouds), ``fitting`` (minimum-area enclosing ellipses), ``conformal`` (calibration of the inflation
factor Delta, marginal and group-conditional).
"""
