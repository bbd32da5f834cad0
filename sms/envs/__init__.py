"""Bodies, senses, arenas, tasks and the TorchRL/gymnasium bridges."""
from sms._preload import preload_triton

preload_triton()  # before dm_control may load EGL: see sms/_preload.py
