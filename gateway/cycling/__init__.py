"""FES-cycling controllers: pure control laws used by the gateway and by plant_sim."""
