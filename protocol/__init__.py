"""vilc.protocol — the contract the server and the client share, and nothing else.

The ``*.proto`` files are the schemas; ``*_pb2.py`` are generated from them
(``python -m vilc.protocol.regen``). :mod:`vilc.protocol.codec` is the only module that turns
messages into bytes and back; :mod:`vilc.protocol.keys` holds the Zenoh key expressions.
"""

from vilc.protocol import common_pb2, model_pb2, robot_pb2, sim_pb2, skill_pb2, state_pb2, stream_pb2

__all__ = ["common_pb2", "model_pb2", "robot_pb2", "sim_pb2", "skill_pb2", "state_pb2", "stream_pb2"]
