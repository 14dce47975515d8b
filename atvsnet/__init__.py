"""atvsnet: A-TVSNet on mvsgeom."""
