"""`ridepool up` / `down`: the services (Redis, dispatcher, repositioner) as child processes,
and the operator token file they leave."""
