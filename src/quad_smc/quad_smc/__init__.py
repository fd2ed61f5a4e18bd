"""The onboard sliding mode controller: eq. (6)–(11), the converter (4) and the mixer inverse."""
