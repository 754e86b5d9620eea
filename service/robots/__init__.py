"""Robot adapters: the protocol, the simulated robot and the HTTP bridge."""
