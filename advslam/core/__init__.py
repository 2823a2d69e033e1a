"""Plumbing every stage shares: provenance (git sha, versions, checksums), the run key and code version that
caches are keyed on, staged run directories, the shared-asset and cache paths, JSON output and the argparse
types the subcommands share. Nothing here knows about SLAM or attacks."""
