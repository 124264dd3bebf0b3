"""MJX UR5 pHRC simulator (DESIGN §7): `ur5` (MjSpec model, DH kinematics, IK), `human` (simulated human),
`scene` (task, obstacles, randomisation), `rollout` (batched episodes), `controllers` (impedance, DCGT,
predictor hook), `interface` (what a controller sees and returns), `geometry` (capsule clearance);
`record`, `plots`, `render` are the shell around them (recordings, figures, frames).
"""
