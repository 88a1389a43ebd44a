<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="30000">
  <ScaleTool name="subject01">
    <mass>72.6</mass>
    <GenericModelMaker><model_file>tiny.osim</model_file><marker_set_file>markers.xml</marker_set_file></GenericModelMaker>
    <ModelScaler>
      <apply>true</apply>
      <scaling_order> measurements</scaling_order>
      <MeasurementSet><objects>
        <Measurement name="b0"><apply>true</apply>
          <MarkerPairSet><objects><MarkerPair><markers> M0 M1</markers></MarkerPair></objects></MarkerPairSet>
          <BodyScaleSet><objects><BodyScale name="b0"><axes> X Y Z</axes></BodyScale></objects></BodyScaleSet>
        </Measurement>
      </objects></MeasurementSet>
      <marker_file>static.trc</marker_file>
      <time_range> 0.5 1.5</time_range>
    </ModelScaler>
    <MarkerPlacer>
      <apply>true</apply>
      <IKTaskSet><objects><IKMarkerTask name="M0"><apply>true</apply><weight>10</weight></IKMarkerTask></objects></IKTaskSet>
      <marker_file>static.trc</marker_file>
      <time_range> 0.5 1.5</time_range>
    </MarkerPlacer>
  </ScaleTool>
</OpenSimDocument>
