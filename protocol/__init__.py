"""The contract between auvfleet processes: key expressions, messages, codec, scenario.

Nothing here imports agents/ or world/, and nothing here (except the optional
:mod:`protocol.transport`) imports zenoh.
"""
