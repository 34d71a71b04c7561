"""
The QoS profiles of dualjoint_ros topics, shared by the nodes and the tools that listen to them.

Loop topics are reliable so that `ros2 topic echo`, the recorder and lockstep never lose a
sample on one host, with keep-last depth 1 so that a late sample is replaced, never queued.
The plant's sample publishers keep the last SAMPLE_HISTORY samples for resending: with a
history of one, a sample a reader lost in transport (seen once under load) is replaced by the
next before it can be resent.  Readers keep depth 1; a resent sample reaching a node after a
newer one is answered with its own (old) stamp, which the plant ignores.  A lockstep plant
keeps LOCKSTEP_SAMPLE_HISTORY samples instead: its loop outruns real time, and a reader outside
it (a recorder, a test's probe) that the machine stood still gets what it missed resent, as long
as the loop has not run that many samples past it (lockstep_real_time_factor bounds how fast it
runs; with 10 kept, a recorder stopped in a composed lockstep run got 1011 of 2001).  A tool
that records loop topics (the monitor, rejoin) reads them with RECORD_QOS: it keeps the last
1000 (2 s at 500 Hz), so a reader that takes in batches or that the machine stalls loses
nothing it has received.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ['CLOCK_QOS', 'DIAGNOSTICS_QOS', 'LOCKSTEP_SAMPLE_HISTORY', 'LOCKSTEP_SAMPLE_QOS',
           'LOOP_QOS', 'RECORD_QOS', 'SAMPLE_HISTORY', 'SAMPLE_QOS']

LOOP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE)
SAMPLE_HISTORY = 10
SAMPLE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=SAMPLE_HISTORY,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
LOCKSTEP_SAMPLE_HISTORY = 5000  # 10 s of simulated time at 500 Hz
LOCKSTEP_SAMPLE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=LOCKSTEP_SAMPLE_HISTORY,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
RECORD_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = 10
CLOCK_QOS = 10
