"""The dispatcher's REST API (FastAPI): `create_app(settings)` in `app`, `ridepool dispatcher` in
`cli`. The routes are thin: wire models (`models`) in, `DispatcherCore` calls, wire models out;
node ids are the network's external ids on the wire (`convert`)."""
