"""Recordings and live views of runs that the robotics ecosystem opens (ROS 2 / Foxglove).

- :mod:`.ros_messages`: the ROS 2 message definitions of the channels, and their CDR encoders;
- :mod:`.run_messages`: one cycle's run-log row -> the messages of :data:`~.run_messages.CHANNELS`;
- :mod:`.mcap_log`: MCAP files of those messages (write, convert a CSV run log, read back);
- :mod:`.live`: a Foxglove WebSocket server of the same channels;
- :mod:`.worker`: both fed from a process of their own, off the control path;
- :mod:`.recorder`: :class:`~.recorder.StreamRecorder`, the loop's recorder that feeds the worker.
"""
