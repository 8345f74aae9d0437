"""Onboard software of one AUV: sans-IO math and state machine, plus a thin Zenoh shell."""
