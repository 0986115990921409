"""Running the stack: `cdpr run` (orchestrate), the bag recorder node, the fault-injection relay node."""
