"""The CAN contract between the plant and the controller, shipped as package data."""
from pathlib import Path

SUSPENSION_DBC = Path(__file__).with_name("suspension.dbc")
