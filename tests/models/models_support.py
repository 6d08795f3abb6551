"""Constants shared by the model tests and their fixtures."""

QUICK_CAMPAIGN = "quick-sim"
# The quick campaign has three one-minute flights: a coarse reduction grid keeps a few hundred examples.
QUICK_CELLS = 40
