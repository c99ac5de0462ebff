"""Zenoh bridges between the joystick host, the robot host, the session service and the
AR headset client. The only package of lfdlog that imports zenoh.
"""
