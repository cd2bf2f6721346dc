<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The mcis_ros graph's Fast DDS participant profile (docs/ros_interfaces.md, "DDS transport").
  `mcis scene`, the benches and scene.launch.py point FASTDDS_DEFAULT_PROFILES_FILE (Fast DDS 3)
  and FASTRTPS_DEFAULT_PROFILES_FILE (Fast DDS 2, Jazzy) at it unless the user set them.

  One change from Fast DDS's defaults: every participant announces itself every 0.25 s
  instead of every 3 s. A process that starts (a restarted node or stream process) learns of
  the participants already running from their announcements: `mcis bench discovery` on the
  2-core VM (306.6 GFLOP/s), seconds from a new publisher to a running subscriber's first
  message: 0.07 s in 7 of 10 and up to 1.98 s with the 3 s period, at most 0.69 s with 0.25 s
  (docs/reliability.md, "Discovery after a restart"). Put your own subscribers on it too
  (set the variable for them): a running subscriber's own period is what a new publisher
  waits for.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="mcis_ros_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>250000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
