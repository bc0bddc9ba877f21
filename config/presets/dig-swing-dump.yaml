# The whole cycle (docs/payload.md): a tare swing, then dig, swing loaded, dump and swing
# back, on the 4-DOF chain (swing free), with the tuned gains on all four joints and an exact
# model. The retained soil (1.3 t/m^3 times the volume dug) rides in the bucket as a payload
# that the observer weighs during each loaded swing.
# Under /** like config/backhoe_dob.yaml, so a later -p still overrides these.
/**:
  ros__parameters:
    cycle: dig-swing-dump
    locked_joints: []
    joint_names: [swing, boom, stick, bucket]
    kp: [900.0]                          # controller_node
    kd: [60.0]                           # controller_node
    k0: [150.0]                          # observer_node
