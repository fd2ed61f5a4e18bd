"""rosbag2-compatible (Jazzy, MCAP) bags: write, read, repair; no ROS graph needed."""

from quad_tools.bag.metadata import TopicRecord, qos_dict
from quad_tools.bag.reader import (
    BagMessage,
    NotABagError,
    TruncatedBagWarning,
    Truncation,
    read_messages,
)
from quad_tools.bag.repair import RepairReport, repair
from quad_tools.bag.schema import message_definition, type_description_hash
from quad_tools.bag.writer import BagWriter

__all__ = ['BagMessage', 'BagWriter', 'NotABagError', 'RepairReport', 'TopicRecord',
           'TruncatedBagWarning', 'Truncation', 'message_definition', 'qos_dict',
           'read_messages', 'repair', 'type_description_hash']
