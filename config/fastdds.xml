<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The mcis_ros graph's Fast DDS participant profile (docs/ros_interfaces.md, "DDS transport").
  `mcis scene`, the benches and scene.launch.py point FASTDDS_DEFAULT_PROFILES_FILE (Fast DDS 3)
  and FASTRTPS_DEFAULT_PROFILES_FILE (Fast DDS 2, Jazzy) at it unless the user set them.
  Two changes from Fast DDS's defaults, both for what a restarted process costs the running
  ones (docs/reliability.md, "Discovery after a restart"):
  - every participant announces itself every 0.25 s instead of every 3 s. A process that
    starts (a restarted node or stream process) learns of the participants already running
    from their announcements: `mcis bench discovery` on the 2-core VM (306.6 GFLOP/s), seconds
    from a new publisher to a running subscriber's first message: 0.07 s in 7 of 10 and up to
    1.98 s with the 3 s period, at most 0.69 s with 0.25 s;
  - the shared-memory transport's healthy_check_timeout_ms is 90 instead of 1000. A
    publisher's first message to a new process opens that process's shared-memory port and
    first waits, in the publishing thread, until the port's listener shows life, which an
    idle listener does every third of the port's timeout (eProsima/Fast-DDS#6535): 333 ms
    by default (and the whole timeout before it where the port is still a killed process's),
    during which every publisher of the process waits, the stream's joint states too. The
    port's owner sets it, so the profile must be on the process that starts.
    `mcis bench discovery`, 25 joins (2-core VM, 283.0 GFLOP/s): a 30 Hz publisher's
    longest wait at the latency probe while a subscriber of another of its topics is killed
    and started again: 9 of 25 joins over 0.1 s (up to 1.34 s) with Fast DDS's defaults,
    none with this profile (at most 0.041 s). The transports are otherwise Fast DDS's built-in
    ones (shared memory on the host, UDPv4 beyond), declared here because a built-in one
    cannot be given settings.
  Put your own processes on it too (set the variable for them): a running subscriber's
  announcement period is what a new publisher waits for, and a restart of a process of yours
  without it can hold the graph's publishers for a third of a second or more.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>mcis_ros_shm</transport_id>
        <type>SHM</type>
        <healthy_check_timeout_ms>90</healthy_check_timeout_ms>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>mcis_ros_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="mcis_ros_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>mcis_ros_shm</transport_id>
          <transport_id>mcis_ros_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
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
