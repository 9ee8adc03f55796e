"""Dome control, capture sessions, RAW decoding and the measurement format."""
