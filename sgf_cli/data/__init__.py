"""The Parquet demo format: schema, writer, reader, validation."""
