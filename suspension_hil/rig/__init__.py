"""`hil rig`: the two real-time processes, their launcher, bus watcher and run folder."""
