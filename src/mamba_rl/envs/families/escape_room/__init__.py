"""Escape Room: find the one door in a circular wall and get out."""
