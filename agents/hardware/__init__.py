"""The agent's hardware shell: the unchanged AgentCore flown with device drivers (docs/at-sea.md).

Each driver is sans-IO (bytes in, reports and bytes out) and tested on recorded device
traffic: :mod:`.gpsd` (gpsd's JSON reports, the fix rule, the clock offset), :mod:`.mavlink`
(an autopilot's guided mode over MAVLink), :mod:`.framing` (radio frames over a serial
modem, COBS with a length and a CRC), :mod:`.geo` (WGS84 to the scenario's metres);
:mod:`.vehicle` turns their reports into the core's Steps and its Acks into device
commands, with the vehicle's own clock; :mod:`.shell` is the thin I/O loop around it.
"""
