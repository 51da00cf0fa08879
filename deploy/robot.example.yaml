# vitac serve --config /etc/vitac/robot.yaml   (check it first: vitac serve --check-config FILE)
# Every key is validated; an unknown or bad key is an error naming the field and this file.
backend: egm                       # ABB YuMi over EGM (sim = the embedded simulator)
policy: onnx
model: /var/lib/vitac/models/vitac_policy.onnx
episodes_dir: /var/lib/vitac/episodes

api:
  host: 0.0.0.0                    # non-loopback binds require a token
  port: 8080
  token_file: /etc/vitac/token     # chmod 600; or set VITAC_API_TOKEN
  stream_fps: 10

logging:
  json_lines: true
  level: INFO

robot:                             # vitac.runtime.robots.egm.EgmConfig + cameras
  bind_host: ""                    # the robot-side network interface
  ports: {left: 6511, right: 6512} # one EGM channel per arm (UDP), 4 ms sample time; = deploy/rapid/SIO.cfg
  feedback_timeout_s: 0.05
  rws_url: http://192.168.125.1    # grippers over RWS; omit to hold the grasp as it is
  rws_timeout_s: 1.0               # every RWS request: a silent controller faults, never hangs
  object: shoelace
  object_kind: 1d
  cameras:
    # capture_latency_s: exposure -> arrival, measured once per camera (docs/robot-bringup.md);
    # frames are stamped with their capture time so each chunk starts where its picture was taken
    top: {source: 0, width: 1280, height: 720, fps: 30, capture_latency_s: 0.10}  # example latencies: measure yours; ZED 2 left image or a GStreamer pipeline
    tactile: {source: /dev/video2, width: 640, height: 480, fps: 30, capture_latency_s: 0.07,
              calibration: /etc/vitac/tactile.npz}   # vitac tactile calibrate (no contact, 30 frames)

controller:                        # vitac.runtime.control.ControllerConfig
  completion_threshold: 0.985
  completion_steps: 3
  max_duration_s: 60
  max_tcp_speed_mps: 0.4               # [m/s], paper V-A
  hold_arm: left                   # the holding arm stays still
  contact_lost_frames: 10
  stale_timeout_s: 0.2
  deadline_fault: true
  servo_process: true              # the 250 Hz loop in its own process, owning the EGM sockets
  servo_priority: 50               # SCHED_FIFO; deploy/vitac.service grants LimitRTPRIO=50
  servo_cpus: [3]                  # a core of its own (Jetson Orin: 6-12 cores)
  inference_cpus: [2]
