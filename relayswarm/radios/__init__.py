"""Radio presets: one TOML file per `--radio NAME` (each names its source)."""
