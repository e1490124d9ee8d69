"""One router per resource: health, stages, signals."""
