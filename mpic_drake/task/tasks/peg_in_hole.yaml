# Peg-in-hole (paper §III-B, docs/architecture.md §6): a 12 mm square peg into a 12.6 mm square
# hole. Check it with `mpic-drake validate`; the same task is
# mpic_drake.task.skills.peg_in_hole_task() (which also adds the paper's elbow bound
# z_elbow in [0.1, 0.55] when asked).
#
# MPs over the global progress s (eq. (12)):
#   [0, 0.2]   move to the start of the demonstration (generated joint path, joint motion)
#   [0.2, 0.5] approach and contact, Cartesian motion along segment 0; ends early on contact
#              (tool-frame f_z > 3 N: the tool pushes into the board)
#   [0.5, 0.7] hybrid slide towards the hole along segment 1, force along the tool's z axis;
#              ends early when the peg has dropped into the hole, and the insertion then
#              follows the hole where the peg found it (relocate: x, y); a slide that ends
#              without the drop searches for the hole (a spiral) before the insertion starts;
#              no surface where the demonstration had one (5 mm past the reference without
#              contact) lifts the peg and fails the task
#   [0.7, 1]   insertion, Cartesian motion along segment 2; a jammed peg triggers a spiral search
#
# Tuned in closed loop on the station (see peg_in_hole_task; the measured reasons are in
# docs/architecture.md §8.4):
# - Q_sdot 1e3 (preset 10) in approach and slide: the path speed must not stall where the
#   horizon reaches into the force-controlled slide, nor over the slide's last 1 %, where the
#   demonstrated force falls to 0 (the demonstrator's peg tipped in);
# - slide K_e z = 5e4 N/m, the board's contact stiffness (the preset's 1e4 overshoots);
# - the slide's force reference starts from the contact the approach met (force_entry:
#   blend): the demonstrated 8.8 N at once, from 0-3 N on a soft or stiff board, landed the
#   peg with 28-32 N;
# - the slide ends when the TCP is 1 mm below the entrance, stated relative to the slide's
#   goal (frame: goal), the demonstrated peg dropped 3.4 mm into the hole: z - goal z <
#   2.4 mm; it moves with the workpiece (and sits deeper than a soft board's penetration under
#   the slide's force). No dwell: the TCP's z is no noisy signal, and each 10 ms more of the
#   slide carries the dropping peg on into the hole's wall;
# - insertion Q_p x, y = 1e3 (preset 1e5): the hole guides the peg (0.3 mm clearance), and
#   stiff tracking of a demonstrated path beside the centre presses the peg into the wall;
# - slide and insertion: the 1 kHz speed guard keeps the TCP at 20 mm/s (guard_speed_max, no
#   rows in the MPC's QP): a peg that sticks and slips, or drops into the hole, releases the
#   PD's stored push as a lunge the 10 ms MPC cannot catch.
name: peg_in_hole
description: Square peg into a square hole after sliding on the board (paper §III-B).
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
    strategy: {preset: cartesian_motion, sdot_ref: 0.1, Q_sdot: 1000.0}
    constraints:
      F_max: [20.0, 20.0, 20.0, 5.0, 5.0, 5.0]
      force_frame: tool
    conditions:
      thresholds:
      - {signal: wrench, axis: fz, frame: tool, greater: 3.0}
      errors:
      - kind: force_exceeded
        limit: 20.0
        axis: force
        reaction: {kind: retreat_up, distance: 0.03}
- name: slide
  mps:
  - name: slide
    span: [0.5, 0.7]
    objective: {segment: 1, pose: true, wrench: true}
    strategy:
      preset: hybrid_force_motion
      sdot_ref: 0.05
      Q_sdot: 1000.0
      K_e: [10000.0, 10000.0, 50000.0, 100.0, 100.0, 100.0]  # tool frame (the preset's)
      force_entry: blend
    constraints:
      F_max: [25.0, 25.0, 25.0, 5.0, 5.0, 5.0]
      force_frame: tool
      guard_speed_max: 0.02
    conditions:
      thresholds:
      - {signal: position, axis: z, frame: goal, smaller: 0.0024}
      errors:
      - kind: force_exceeded
        limit: 31.25
        axis: force
        reaction: {kind: retreat_up, distance: 0.03}
      - {kind: stuck, limit: 3.0, reaction: {kind: hold}}
      - kind: no_contact
        limit: 0.005
        axis: fz
        frame: tool
        contact_force: 1.0
        reaction: {kind: retreat_up, distance: 0.03}
      # The hole not where it was demonstrated: 1 s of pressing with 5 N at the centre, then an
      # Archimedean spiral out to 4.5 mm, 0.5 mm apart (under twice the 0.3 mm clearance), at
      # 6 mm/s (22.2 s in all), tracked softly in x, y (Q_p 1e4), the TCP at most 10 mm/s (the
      # speed guard's bound: the drop into the hole braked) and the lateral push taken back
      # over 8 N (the guard's force part at 0.8 x 10 N: a peg caught on the rim is not dragged
      # over it); found when the TCP has dropped 1 mm for 30 ms, and the insertion starts there.
      - kind: missed
        reaction: {kind: spiral, spiral_radius: 0.0045, spiral_pitch: 0.0005, spiral_force: 5.0,
                   spiral_depth: 0.001, duration_s: 22.2, timeout_s: 27.2, max_retries: 1,
                   spiral_press_s: 1.0, spiral_found_dwell_s: 0.03,
                   spiral_lateral_weight: 10000.0, spiral_speed_max: 0.01,
                   spiral_lateral_force_max: 10.0, relocate: true}
      relocate: [x, y]
- name: insert
  mps:
  - name: insert
    span: [0.7, 1.0]
    objective: {segment: 2, pose: true}
    strategy:
      preset: cartesian_motion
      sdot_ref: 0.05
      Q_p: [1000.0, 1000.0, 100000.0, 10000.0, 10000.0, 10000.0]
    constraints:
      F_max: [30.0, 30.0, 30.0, 5.0, 5.0, 5.0]
      force_frame: tool
      guard_speed_max: 0.02
    conditions:
      errors:
      - kind: force_exceeded
        limit: 37.5
        axis: force
        reaction: {kind: retreat_up, distance: 0.03}
      # The peg jams on the rim: an Archimedean spiral (4 mm, 1 mm per turn, 8 s) pressing
      # down with 5 N, its lateral push taken back over 8 N (a jammed peg dragged across the
      # hole's wall took 50 N), once; it succeeds when the TCP drops 2 mm, and the insertion
      # resumes.
      - kind: stuck
        limit: 2.0
        reaction: {kind: spiral, duration_s: 8.0, timeout_s: 12.0, max_retries: 1,
                   spiral_lateral_force_max: 10.0}
