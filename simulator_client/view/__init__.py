"""`ridepool view`: a finished run's events replayed on the fleet map."""
