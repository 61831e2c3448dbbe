<?xml version="1.0" encoding="UTF-8" ?>
<!--
  RockAR remote-viewing Fast DDS profile: an explicit opt-in (ROCKAR_REMOTE=1, or
  ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, or ROS_STATIC_PEERS set). Same 32 MiB shared memory for local
  nodes, UDPv4 on every interface so a viewer / recorder on another host can join. There is no DDS
  Security in this Fast DDS build: anyone on the same network who knows the domain can read and publish.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>shm_big</transport_id>
        <type>SHM</type>
        <segment_size>33554432</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>udp_all</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="rockar_remote" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>shm_big</transport_id>
          <transport_id>udp_all</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
