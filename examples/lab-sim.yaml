# forcectl run --config examples/lab-sim.yaml
#
# The wall-clock runner with simulated backends: the simulated REMS with a simulated
# surgeon's hand on the drilling world and the simulated wrist and drill sensors (200 Hz,
# own timestamps), all at 1 kHz in a process of their own, as real hardware is a device of
# its own. The simulated surgeon presses the deadman 0.5 s after the start (after the
# tare): that engages. After a force fault it pulls the tool back out (the recovery mode
# admits only that) and resets. Keys (+ Enter): r reset, d disengage, t re-tare, q stop.
# Ctrl-C (or SIGTERM) stops: zero velocity, drill off, robot stopped, recording closed.
robot:
  kind: simulated
  surgeon: novice
  seed: 0
  grab_s: 0.5
  fault_reset_s: 0.5          # the simulated surgeon's wait after a fault before the reset
  process: true               # false: the simulation on threads of the control process
sensors:
  wrist: {kind: simulated}
  drill: {kind: simulated}
anatomy: phantom
registration: from_robot      # the simulator placed the anatomy; on hardware: a 4 x 4 T_patient_from_base [m]
tables: {}                    # structures: my-structures.yaml (thresholds, margins)
recording: lab-sim.mcap       # written in the working folder
control:
  rate_hz: 500
  engage: deadman             # api | key (Enter) | deadman
  duration_s: 20              # null: until Ctrl-C
  tare_s: 0.1
  startup_timeout_s: 2.0
  priority: none              # fifo | nice | none (fifo needs CAP_SYS_NICE; refused and said otherwise)
  pacing: sleep               # sleep | spin | guard (guard: keep every CPU awake; for a VM, with fifo)
