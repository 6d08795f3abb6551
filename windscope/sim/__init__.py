"""The campaign simulator: wind field, vehicle dynamics, sensors and native raw-format writers."""
