"""The DAQ wire protocols (docs/serial-protocol.md, docs/can-protocol.md), shared by the host's
drivers (drivers/) and the emulated devices (hal_sim/).

Pure definitions, by layer, that import nothing of the host side (no configuration, loop,
daemon, bus, drivers or simulated rig), so that a board's test harness can use them alone:

- `messages` and `facts`: what host and device say (the messages, the handshake's facts, the
  status bits), whatever the link;
- `scaling`: device codes ↔ SI units, from the facts;
- `serial_frames` (with `cobs` and `crc16`): the serial link's frames;
- `can_frames` (with `ufm_daq.dbc` for standard CAN tools): the CAN link's identifiers and frames.
"""
