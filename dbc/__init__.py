"""The CAN contract between the plant and the controller, shipped as package data."""
from pathlib import Path

SUSPENSION_DBC = Path(__file__).with_name("suspension.dbc")


def contract_senders(path: Path = SUSPENSION_DBC) -> dict[str, str]:
    """Message name -> the node that sends it, read from the DBC's BO_ lines without cantools
    (what checking a SecOC key file needs, before anything heavier is imported)."""
    import re
    return {m.group(1): m.group(2) for m in
            re.finditer(r"^BO_ \d+ (\w+): \d+ (\w+)", path.read_text(), re.MULTILINE)}
