"""The `mocap` command line: argument parsing, progress and exit codes; the work is done in `mocap`."""
