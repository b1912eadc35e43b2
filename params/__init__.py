"""ROS 2 parameter files for ``mapless node`` (``--params NAME`` or ``--ros-args --params-file``).

Data only; :func:`mapless.runtime.ros.paramfiles.params_file` finds them by robot name.
"""
