"""Readers of every raw format, format detection and the campaign time base."""
