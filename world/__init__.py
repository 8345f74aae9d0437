"""The world simulator: true clock, vehicles, currents, GPS, radio relay, run record."""
