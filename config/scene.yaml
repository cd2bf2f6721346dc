# Copyright 2026 The mcis_ros authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.
#
# Parameters of the mcis_ros scene nodes (ROS 2 parameter file; any namespace matches).
# Generated from the defaults in mcis_ros/core/config.py: `mcis scene --print-params`.
# test/core/test_scene_yaml.py fails when this file and the configs disagree.
# Use it with `ros2 launch mcis_ros scene.launch.py params_file:=<copy>` or
# `mcis scene --params <copy>`. Above each parameter: its description, then what it accepts
# (the nodes refuse anything else, at start-up and when set while running).

# every node: the scene, shared by synthesis and clustering (both must plan alike)
/**:
  ros__parameters:
    scene:
      # most real characters the scene accepts
      # accepts: an integer in [1, 1024]
      max_characters: 256
      # group generation: 'batched' or 'sequential' (Algorithm 1)
      # accepts: 'batched' or 'sequential'
      generation: 'batched'
      # a re-clustering must save this much per cluster (m)
      # accepts: a number in [0, 100]
      cluster_hysteresis_m: 0.75
      # real characters with virtual partners farther apart are not paired (m)
      # accepts: a number in [0, 1000]
      max_pair_distance_m: 4.0
      # initial layout: distance between cluster centres (m)
      # accepts: a number in [0, 100]
      cluster_spacing_m: 4.0
      # initial layout: group offset from its cluster centre (m)
      # accepts: a number in [0, 100]
      group_offset_m: 1.1
      # automatic placement distance beyond the scene (m)
      # accepts: a number in [0, 100]
      spawn_distance_m: 2.0
      # add_character refuses a spawn pose farther than this from the origin (m; at most 900: the URDF's root joints are limited to +-1000 m)
      # accepts: a number in (0, 900]
      spawn_radius_m: 100.0
      # frames of motion history kept per character (0: all)
      # accepts: an integer in [0, 1000000]
      history_frames: 120
      guidance:
        # apply classifier guidance while denoising
        # accepts: true or false
        enabled: true
        # social threshold tau on the SQUARED hip distance (m^2)
        # accepts: a number in (0, 100]
        tau_m2: 1.0
        # step on the social-distance term per denoising step
        # accepts: a number in [0, 10]
        social_scale: 0.15
        # step on the acceleration term per denoising step (< 1/16)
        # accepts: a number in [0, 0.0625) (larger steps make the smoothing oscillate)
        smooth_scale: 0.05
        # frames around the clip boundary of the acceleration term
        # accepts: an integer in [3, 1000]
        smooth_window: 10
        # gradient steps of the acceleration term per denoising step
        # accepts: an integer in [1, 100]
        smooth_iterations: 4
        # cap of one social push per frame and denoising step (m)
        # accepts: a number in [0, 10]
        max_step_m: 0.25
        # partners whose pelvises come closer are pushed apart (m; 0: off; not in the seed)
        # accepts: a number in [0, 10]
        partner_min_m: 0.5
        # step on the body-collision term of partners per denoising step: each joint of two overlapping bone capsules moves by this times the overlap (0: off; not in the seed; mcis_ros/core/interaction/collision.py)
        # accepts: a number in [0, 1]
        collision_scale: 0.3
        # capsule overlap between partners the collision term leaves alone (m; salsa partners touch: the held-out takes overlap by up to 0.04 m in most contact frames)
        # accepts: a number in [0, 1]
        collision_tolerance_m: 0.02
        # the collision term acts on the denoising steps from this share of the run on (0: every step; the first x0 estimates are coarse, and the term costs a few % of a step)
        # accepts: a number in [0, 1)
        collision_start: 0.5
        # the collision term is computed on every this many generated frames and interpolated between them
        # accepts: an integer in [1, 1000]
        collision_stride: 3
        # generated frames over which a jump at the clip boundary is blended away (0: off; not in the seed)
        # accepts: an integer in [0, 1000]
        continuity_frames: 15
        # DDIM steps social_scale is set for: a run of S < this steps scales each social push by sqrt(calibration_steps / S), so that fewer pushes still keep groups apart (the live graph lowers S under load; 0: off)
        # accepts: an integer in [0, 1000]
        calibration_steps: 8
        # batched generation: characters farther than 2 sqrt(tau) + this from both of a group at the clip start are left out of its social term (m), which only reaches 2 sqrt(tau); dancers cover at most 1.5 m in 1 s in the data
        # accepts: a number in [0, 10000]
        neighbour_margin_m: 4.0

# the synthesis node
/**/synthesis:
  ros__parameters:
    # real characters at start
    # accepts: an integer in [1, 1024]; read-only while the node runs
    characters: 8
    # random seed of the scene (noise, layout)
    # accepts: an integer in [0, 4294967295]; read-only while the node runs
    seed: 0
    # joint-state stream rate (Hz); must equal the model frame rate
    # accepts: a number in [1, 60]; read-only while the node runs
    fps: 30.0
    # model checkpoint stem (empty: the shipped model)
    # accepts: a string; read-only while the node runs
    model: ''
    # DDIM steps per clip (the most; see adaptive_steps)
    # accepts: an integer in [1, 1000]
    sample_steps: 8
    # use fewer steps (down to min_sample_steps) while clips take longer than step_budget of their duration
    # accepts: true or false
    adaptive_steps: true
    # fewest DDIM steps adaptive_steps may use (capped at sample_steps)
    # accepts: an integer in [1, 1000]
    min_sample_steps: 4
    # distilled few-step student that generates the clips while they run over step_budget at min_sample_steps (docs/distill.md): a checkpoint stem; '' the shipped student, used only with the model it was distilled from; 'none': no fast model
    # accepts: a string; read-only while the node runs
    fast_model: ''
    # fraction of a clip duration that generating it may take
    # accepts: a number in (0, 1]
    step_budget: 0.7
    # refuse joins once this many real characters stream ("at capacity"; 0: once the last clips took longer than their duration at min_sample_steps, i.e. generation cannot keep up; docs/ros_interfaces.md)
    # accepts: an integer in [0, 1024]
    capacity_characters: 0
    # DDIM timestep spacing of the live clips: 'quadratic' keeps clips at the few steps the graph runs under load as smooth as the full-step reference (docs/performance.md); 'trailing', 'leading', or 'model' (the model's own)
    # accepts: 'quadratic', 'trailing', 'leading' or 'model'; read-only while the node runs
    sample_spacing: 'quadratic'
    # clips generated ahead of playback (the stream plays them while a dead child or node restarts; 3 on a machine a third as fast: docs/reliability.md, faults run 13)
    # accepts: an integer in [1, 100]
    lookahead_clips: 2
    # wait this long for the clustering node (s)
    # accepts: a number in [0, 10]
    cluster_timeout_s: 0.15
    # wait this long for planner decisions (s)
    # accepts: a number in [0, 10]
    decision_timeout_s: 0.3
    # fixed frame of all published poses
    # accepts: a non-empty string
    frame_id: 'world'
    # torch threads of the generation process (1 leaves a core to the streams and the other nodes)
    # accepts: an integer in [1, 256]; read-only while the node runs
    threads: 1
    # the denoiser's inference backend: 'auto' (ONNX Runtime where installed, else torch), 'torch' or 'onnxruntime' (pip install mcis_ros[onnx]); the same clips within float rounding, ONNX Runtime 1.1-1.5x faster on the one thread of the generation process (docs/performance.md)
    # accepts: 'auto', 'torch' or 'onnxruntime'; read-only while the node runs
    model_backend: 'auto'
    # publish the trajectories of virtual characters (the visualizer ghosts them; clip_roots has them anyway)
    # accepts: true or false
    publish_virtual: true
    # start the generation process from a fork server that has torch loaded (started with the node): a dead generation process is replaced about 1.4 s sooner, for one more process of about 550 MB resident, most of it shared with the generation process (docs/reliability.md)
    # accepts: true or false; read-only while the node runs
    fork_server: true
    # nice increment of the generation process (0-19) so that the streams and the other nodes get the CPU first (no gain measured on the 2-core VM, docs/performance.md)
    # accepts: an integer in [0, 19]; read-only while the node runs
    generation_niceness: 0
    # Linux scheduling policy of the generation process: 'other' (normal), 'batch' or 'idle' (preempted at once by any other task that wakes; unprivileged; no gain for subscribers measured with the default transports, docs/performance.md)
    # accepts: 'other', 'batch' or 'idle'; read-only while the node runs
    generation_policy: 'other'
    # the stream process stops the generation process (SIGSTOP, then SIGCONT) for this long from each due frame while more than a clip is buffered ahead, so that the subscribers of the frame get the cores; never while generation is behind (0: off; below half a frame; docs/performance.md)
    # accepts: a number in [0, 16.6667) ms (half a frame at fps 30); read-only while the node runs
    generation_yield_ms: 5.0
    # per-clip trajectory bursts are held back from 3 ms before each due frame until this long after it, so that their readers (planner, visualizer) never take a core from the frame's subscribers (0: no hold; docs/performance.md)
    # accepts: a number in [0, 25.3333] ms (at fps 30, 5 ms of each frame must stay open to the bursts)
    trajectory_quiet_ms: 6.0
    # SCHED_FIFO priority of the stream process (1-99; 0: normal scheduling); needs CAP_SYS_NICE or an rtprio limit (as ros2_control, which asks for 50 too), a refusal is logged once and the stream runs normally
    # accepts: an integer in [0, 99]; read-only while the node runs
    stream_priority: 50
    # resume file: the scene as its playing clip ends, written as each clip starts playing and read at start, so that a node restarted after a crash (or a restarted child) goes on with the same characters, partners and clip counter (empty: $ROS_HOME/mcis/domain<ROS_DOMAIN_ID>_<namespace>_<node>.resume, ROS_HOME defaulting to ~/.ros; removed when the node stops cleanly; docs/ros_interfaces.md, "Faults")
    # accepts: a string; read-only while the node runs
    resume_file: ''
    # resume only from a resume file written at most this long ago (s; an older one is from an earlier run); 0: never resume and write no file
    # accepts: a number in [0, 3600]; read-only while the node runs
    resume_max_age_s: 30.0

# the planner node
/**/planner:
  ros__parameters:
    # re-grouping policy: 'learned', 'random' or 'keep'
    # accepts: 'learned', 'random' or 'keep'; read-only while the node runs
    policy: 'learned'
    # a shipped planner by name (mcis model planners) or a weights stem (empty: the shipped default)
    # accepts: a string; read-only while the node runs
    planner: ''
    # seed of the random policy
    # accepts: an integer in [0, 4294967295]; read-only while the node runs
    seed: 0
    # publish the decided clusters after this wait (s)
    # accepts: a number in [0.001, 10]
    decision_wait_s: 0.2

# the visualizer node
/**/visualizer:
  ros__parameters:
    # marker publishing rate (Hz); the most, see cpu_budget
    # accepts: a number in [0.1, 1000]
    rate_hz: 15.0
    # largest share of one core that drawing and publishing markers may take: ticks are skipped to stay within it, so large scenes get fewer marker updates, never a slower graph (0: no limit)
    # accepts: a number in [0, 1]
    cpu_budget: 0.25
    # frame of the markers
    # accepts: a non-empty string
    frame_id: 'world'
    # virtual characters: 'ghost', 'hide' or 'show'
    # accepts: 'ghost', 'hide' or 'show'
    virtual: 'ghost'
    # draw name labels
    # accepts: true or false
    labels: true
    # draw a line between partners
    # accepts: true or false
    partner_lines: true
    # draw an outline around each 4-cluster
    # accepts: true or false
    cluster_outlines: true
    # motion and skeletons: 'clip_motion' (the scene-wide clip_motion and skeletons messages, no subscription per character), 'trajectory' (each character's trajectory per clip and robot_description) or 'joint_states' (a real character's 30 Hz stream)
    # accepts: 'clip_motion', 'trajectory' or 'joint_states'; read-only while the node runs
    source: 'clip_motion'
    # draw markers this long after a frame's due time (from the trajectory stamps), so that drawing never takes a core while the frame goes out to its subscribers; not with source joint_states (0: a free-running timer; docs/performance.md)
    # accepts: a number in [0, 100) ms
    frame_offset_ms: 8.0
