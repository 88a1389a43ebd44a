<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="30000">
  <MarkerSet>
    <objects>
      <Marker name="M0"><body>b0</body><location> 0.1 0 0</location><fixed>false</fixed></Marker>
      <Marker name="M1"><socket_parent_frame>/bodyset/b1</socket_parent_frame><location>0 -0.1 0</location><fixed>true</fixed></Marker>
    </objects>
  </MarkerSet>
</OpenSimDocument>
