"""`hil bench`: every figure of the project beside its baseline, measured in one run."""
