"""rosbag2 MCAP bags: the writer (mcap_bag) and the raw-subscription recorder (recorder)."""

from .mcap_bag import (
    BagFormatError,
    BagRepair,
    BagSummary,
    BagTopic,
    BagWriterError,
    McapBagWriter,
    McapScan,
    message_definition,
    qos_to_dict,
    repair_bag,
    scan_mcap,
)

__all__ = [
    "BagFormatError",
    "BagRepair",
    "BagSummary",
    "BagTopic",
    "BagWriterError",
    "McapBagWriter",
    "McapScan",
    "message_definition",
    "qos_to_dict",
    "repair_bag",
    "scan_mcap",
]
