"""The NT-ARS wire protocol, shared by the station's unit driver and the simulated firmware.

`framing` turns bytes into frames and back; `messages` packs and unpacks each frame type's payload.
See docs/protocol.md for the byte-level description."""
