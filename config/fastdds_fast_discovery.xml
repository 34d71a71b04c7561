<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for a quick rejoin after a node restarts (issue 11, item 3).

  Loaded by every process that has FASTRTPS_DEFAULT_PROFILES_FILE pointing at this file
  (scripts/start_system.sh, scripts/demo and the fault suite's nodes set it; a stock Jazzy
  user exports it, see docs/performance.md).  Only the discovery timing differs from the Fast DDS 2.14 defaults
  (in brackets); transports, QoS and ROS_AUTOMATIC_DISCOVERY_RANGE are left to rmw_fastrtps:
  - a new participant announces itself 20 times, 50 ms apart [5 times, 100 ms apart], so a
    node started on a loaded machine is heard by the others at once;
  - every participant announces itself every 0.1 s [3 s]: measured, a restarted node
    waited for the others' next periodic announcement before its topics matched, up to 3 s
    with the defaults and up to 0.5 s with a 0.5 s period.  The price, measured with six
    idle participants: 0.6 % of a core each (0.1 % with 0.5 s);
  - the lease (a participant that stopped announcing is dropped) stays at the default 20 s:
    a 3 s lease was tried and, on a machine loaded to 9 runnable processes per core, dropped
    a live participant and left two nodes unmatched for more than 30 s.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="dualjoint_fast_discovery" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>20</count>
              <period>
                <sec>0</sec>
                <nanosec>50000000</nanosec>
              </period>
            </initialAnnouncements>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>100000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
