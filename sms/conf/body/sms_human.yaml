# The sms_human body (sms.envs.body registry). Sense options: <sense>: {noise_std, delay, update_interval}.
name: sms_human     # body registry name or a path to a MuJoCo XML with muscle actuators
senses: {}   # e.g. {joint_vel: {noise_std: 0.01, delay: 1}}
