"""PRN-Wind: PRN with a random wind on every step."""
