"""Radio channel (3GPP TR 38.901), PER map, and the Zenoh link emulator."""
