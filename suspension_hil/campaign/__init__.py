"""Campaigns: many offline runs from one spec, a tidy table, a summary over seeds, resumable."""
