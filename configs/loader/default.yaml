# How DeepAccident scenarios are read (ccot.data.deepaccident.LoaderConfig).
agent: ego_vehicle            # viewing agent: its label files and pose define the ego
velocity_source: recomputed   # recomputed (central differences of 10 Hz tracks) | stored (files' vx, vy)
collision_frame_offset: 0     # [frames] added to the last saved frame of an accident recording
min_frames: 6                 # scenarios with fewer label files are refused (official script: > 5)
cameras: [Camera_Front, Camera_FrontLeft, Camera_FrontRight, Camera_Back, Camera_BackLeft, Camera_BackRight]
