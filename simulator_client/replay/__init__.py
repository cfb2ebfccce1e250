"""Replay mode: the client that drives the dispatcher service over HTTP and `ridepool replay`."""
