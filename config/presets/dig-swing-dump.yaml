# The whole cycle (docs/payload.md): a tare swing, then dig, swing loaded, dump and swing
# back, on the 4-DOF chain (swing free), with the tuned gains on all four joints and an exact
# model. The retained soil (1.3 t/m^3 times the volume dug) rides in the bucket as a payload
# that the observer weighs during each loaded swing.
/**:
  ros__parameters:
    cycle: dig-swing-dump
    locked_joints: []
    joint_names: [swing, boom, stick, bucket]
controller_node:
  ros__parameters:
    kp: [900.0]
    kd: [60.0]
observer_node:
  ros__parameters:
    k0: [150.0]
