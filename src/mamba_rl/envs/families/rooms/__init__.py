"""Rooms-N: a row of N rooms, a goal hidden in a corner of each, to be found in order."""
