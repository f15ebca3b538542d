"""the tablet gateway service: tutor and replay pages, a WebSocket bridge to the services."""
