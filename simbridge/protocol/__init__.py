"""The MAVLink vocabulary both sides share, with no I/O: framing (pymavlink), MAVLink 2
signing, PX4's modes and parameter encoding."""
