"""Harnesses that check a property of the product end to end, for the test suite and to run at a larger size:
`kill_anywhere` (a training run SIGKILLed at random moments and resumed loses nothing)."""
