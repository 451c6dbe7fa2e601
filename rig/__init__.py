"""The only code that knows both nodes: scenarios, lockstep simulation, metrics, reports, CLI."""
