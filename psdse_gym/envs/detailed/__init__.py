"""Dynamic state estimation on the detailed (PSS/E-data) systems: machines with exciters and governors."""
