"""The robot program: a pure behaviour-based controller (paper section 3), its bearing
estimators, and the drivers that connect it to the simulator or to hardware."""
