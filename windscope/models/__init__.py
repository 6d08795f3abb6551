"""Wind observers: example building, models, training, metrics, registry and reports."""
