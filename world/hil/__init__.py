"""Hardware in the loop, the world's side: it plays a vehicle's devices (docs/at-sea.md).

:mod:`.nmea` writes a GPS receiver's NMEA 0183 sentences for gpsd; :mod:`.autopilot`
answers MAVLink as an ArduSub or ArduRover style autopilot in its guided mode. Both are
sans-IO; the world's core stays unchanged.
"""
