"""The shared kernel: network, zones, domain, schedules, scenario and fleet-state stores.

Nothing here imports a web framework, a Redis client at module level of the algorithm code, or
reads the clock: time and randomness are arguments.
"""
