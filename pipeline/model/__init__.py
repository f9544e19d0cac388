"""The rig model: geometry, platform kinematics, equations of motion, fast integrator."""
