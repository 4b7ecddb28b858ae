"""fivebar-fmi system level: SSP packaging, the co-simulation master, campaigns and the `fivebar` CLI."""
