"""Physics both nodes share: the quarter-car model and the ISO 8608 road statistics.

The plant steps this model; the controller designs its estimator and laws from its own
(nominal) copy of it. Neither node imports the other.
"""
