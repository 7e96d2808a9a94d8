"""Scanning guidance for a printed part: where the lamp and the phone go, in words and a picture."""
