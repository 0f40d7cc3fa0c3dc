"""Command-line entry points of ``python -m gcs_mec`` (one module per subcommand)."""
