"""The offline lockstep simulation and the metrics of a run."""
