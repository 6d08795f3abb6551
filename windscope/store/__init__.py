"""The warehouse: layout, catalog, MCAP archive, Delta tables, views, export and integrity check."""
