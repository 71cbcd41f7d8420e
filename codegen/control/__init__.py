"""Stage 3, control: the laws that run, and the closed-loop simulation of them.

Modules:
  law          - the input-output linearizing law of eq. (28) for the kernel
  joint_servo  - the robust structure's collocated joint servo (PD/PID, strain-rate damping)
  sim          - batch closed-loop simulation of references on plants (the C kernel)
  arrival      - the end-error criterion the servo's bandwidth is chosen against and verify passes on
"""
