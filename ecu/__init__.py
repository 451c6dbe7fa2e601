"""What any node on a CAN bus needs; knows nothing of suspensions."""
