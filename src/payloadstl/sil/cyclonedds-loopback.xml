<?xml version="1.0" encoding="UTF-8"?>
<!-- payloadstl's Cyclone DDS configuration: loopback only. Binds to 127.0.0.1, multicast off,
     discovery by unicast to the peer 127.0.0.1 only: nothing leaves this machine.
     Tests and CI always use it; point CYCLONEDDS_URI at your own to fly on a network. -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain id="any">
    <General>
      <Interfaces>
        <NetworkInterface address="127.0.0.1"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>40</MaxAutoParticipantIndex>
      <Peers>
        <Peer address="127.0.0.1"/>
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
