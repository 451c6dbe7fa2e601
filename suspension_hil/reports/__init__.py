"""Reports: the paper reproduction and the figures of runs."""
