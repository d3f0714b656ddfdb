"""sim_plant: the plant simulator: motor drives, the 2-DOF arm and the wearer's EMG."""
