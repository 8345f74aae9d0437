"""The contract between auvfleet processes: key expressions, messages, codec, scenario.

Nothing here imports agents/ or world/, and nothing here (except the optional
:mod:`protocol.transport`, :mod:`protocol.zenoh_config` and :mod:`protocol.router`)
imports zenoh.
"""
