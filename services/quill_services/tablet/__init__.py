"""the tablet service: the web gateway between browsers and the bus (tutor, replay, study)."""
