"""pydantic message models: the single source of every shape on the wire (JSON)."""
