"""The real-time runtime: periodic loop, lifecycle, per-cycle records, Rerun traces and viewer."""
