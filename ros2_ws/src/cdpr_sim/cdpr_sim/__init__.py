"""100 Hz plant simulator of a suspended CDPR with cable wrapping on a cylinder, and plant backends."""
