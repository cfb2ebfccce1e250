"""The simulated world: vehicles moving on the network, the events they emit, the event checks."""
