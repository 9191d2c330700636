"""The Foxglove side of the live view: its channels, the conversion of ROS messages to
Foxglove schemas (through msg_bridges) and the WebSocket server / MCAP writer setup. Shared
by the live_view node and `multicam-drive view`, so it sits below both."""
