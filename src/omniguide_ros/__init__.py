"""The thin ROS side shared by every node shell: start-up, parameters, message conversions.

Nothing here computes anything the thesis defines; that is omniguide_core's job.
"""
