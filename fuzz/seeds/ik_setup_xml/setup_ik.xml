<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="30000">
  <InverseKinematicsTool name="subject01">
    <model_file>tiny.osim</model_file>
    <IKTaskSet name="tasks">
      <objects>
        <IKMarkerTask name="M0"><apply>true</apply><weight>10</weight></IKMarkerTask>
        <IKMarkerTask name="M1"><apply>false</apply><weight>1</weight></IKMarkerTask>
        <IKCoordinateTask name="knee"><apply>true</apply><weight>1000</weight><value_type>default_value</value_type></IKCoordinateTask>
      </objects>
    </IKTaskSet>
    <marker_file>walk.trc</marker_file>
    <time_range> 0.4 1.6</time_range>
    <output_motion_file>walk_ik.mot</output_motion_file>
  </InverseKinematicsTool>
</OpenSimDocument>
