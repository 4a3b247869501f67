"""File formats: readers and writers convert units and axes at this edge (metres and Z-up inside)."""
