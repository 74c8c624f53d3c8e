# Snap assembly of a 3.5 mm audio plug into its socket on the task board (paper §III-A,
# docs/architecture.md §6). Check it with `mpic-drake validate`; the same task is
# mpic_drake.task.skills.snap_assembly_task("audio").
#
# MPs over the global progress s (eq. (12)):
#   [0, 0.2]   move to the start of the demonstration (generated joint path, joint motion)
#   [0.2, 0.5] Cartesian motion along demonstration segment 0
#   [0.5, 1]   hybrid force/motion insertion along segment 1 (preset snap_insert): force
#              along the tool's z axis (the tool points down: tool z = -world z), motion
#              in the other directions; stuck on the board's face beside the socket (the
#              board moved): search for the socket; stuck before the latch: press through.
# The 3.5 mm jack needs <= 20 N (vendor figures citing IEC 60512-13-1): the insertion bounds
# |F| at 30 N and reacts above 37.5 N.
name: snap_audio
description: >-
  Snap assembly of a 3.5 mm audio plug into its socket on the task board (paper §III-A).
tool_axes: [x, -y, -z]
skills:
- name: move_to_start
  mps:
  - name: move_to_start
    span: [0.0, 0.2]
    objective: {segment: null, generated: to_next_start, joint: true, pose: false}
    strategy: {preset: joint_motion, sdot_ref: 0.1}
    conditions:
      errors:
      - {kind: timeout, limit: 15.0, reaction: {kind: hold}}
- name: approach
  mps:
  - name: approach
    span: [0.2, 0.5]
    objective: {segment: 0, pose: true}
    strategy: {preset: cartesian_motion, sdot_ref: 0.1}
    conditions:
      errors:
      - {kind: timeout, limit: 15.0, reaction: {kind: hold}}
- name: insert
  mps:
  - name: insert
    span: [0.5, 1.0]
    objective: {segment: 1, pose: true, wrench: true}
    # The MPC's model carries the measured wrench along tool z only: a plug in its socket
    # (0.1 mm of clearance) whose path is a little off the socket's axis meets the wall, and a
    # model that carried the wall's lateral force pushed harder each cycle to overcome it
    # (5 N, then 17 N within 1.5 s) until the plug popped out (see docs/architecture.md §8.4).
    strategy: {preset: snap_insert, sdot_ref: 0.05, model_wrench: force_axes}
    constraints:
      F_max: [30.0, 30.0, 30.0, 5.0, 5.0, 5.0]
      force_frame: tool
      # Bounds the TCP speed the MPC predicts (stored PD deflection included), which brakes
      # the plug's run to the stop once the detent gives (see mpic_drake.task.skills.snap_insert):
      # at 15 mm/s the plug met its stop at 17 mm/s with 46 N (seed 0), at 10 mm/s with 25 N.
      tcp_speed_max: 0.010
    conditions:
      # Seated: the TCP within 0.5 mm of the MP's goal height (frame: goal, world axes), the
      # demonstrated plug at its stop, for 50 ms. Moves with the workpiece (--goal-offset).
      thresholds:
      - {signal: position, axis: z, frame: goal, smaller: 0.0005, dwell_s: 0.05}
      errors:
      # The force bound failed to hold: lift off 3 cm, then hold (the task fails).
      - kind: force_exceeded
        limit: 37.5
        axis: force
        reaction: {kind: retreat_up, distance: 0.03}
      # Stuck on the board's face, more than 13 mm above the seated height (the socket is
      # 14 mm deep; a plug that has entered it by 1 mm or more is pressed through, below): the
      # socket is not where it was demonstrated. Search for it: 1 s of pressing with 8 N, then
      # an Archimedean spiral out to 7 mm (the board's +-3 mm and +-2 deg at the socket's 90 mm
      # from the board's centre), 2 mm apart, at 4 mm/s (the pin's edge catches the 3.7 mm
      # opening when it passes slowly), tracked softly in x, y, the TCP at most 10 mm/s and the
      # lateral push taken back over 8 N; found on a 2 mm drop, and the insertion goes on where
      # it was found, from where the plug stood on its path.
      - kind: stuck
        limit: 2.5
        min_progress: 0.006
        when: {signal: position, axis: z, frame: goal, greater: 0.013}
        reaction: {kind: spiral, spiral_radius: 0.007, spiral_pitch: 0.002, spiral_force: 8.0,
                   spiral_depth: 0.002, duration_s: 20.2, timeout_s: 25.2, max_retries: 1,
                   spiral_press_s: 1.0, spiral_found_dwell_s: 0.03,
                   spiral_lateral_weight: 10000.0, spiral_speed_max: 0.01,
                   spiral_lateral_force_max: 10.0, relocate: true}
      # Stuck before the latch: the demonstrated force peak equals the latch's resistance
      # (quasi-static push) and the DMP smooths it lower, so tracking F* stalls just before
      # the latch (see mpic_drake.task.skills.snap_insert). Less than 0.006 progress in 2.5 s:
      # press through with 1.1 x the latch's 12 N peak (the worker's push, reached within
      # 1 s from the force measured then) and a 0.5 mm wiggle until the plug drops 1.5 mm,
      # then resume (twice at most). The same reaction frees a plug sitting on the socket's rim.
      - kind: stuck
        limit: 2.5
        min_progress: 0.006
        reaction: {kind: spiral, spiral_force: 13.2, spiral_radius: 0.0005,
                   spiral_pitch: 0.00025, spiral_depth: 0.0015, spiral_force_ramp_s: 1.0,
                   duration_s: 20.0, timeout_s: 25.0, max_retries: 2}
      # The span over and the plug not seated: hold, the task fails (a plug left on the
      # board's face beside a moved socket is no success).
      - {kind: missed, reaction: {kind: hold}}
