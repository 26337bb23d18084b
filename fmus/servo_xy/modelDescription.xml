<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="ServoXY"
  guid="{6b50b0af-191e-42e9-a194-b12cbd44c67b}"
  description="x-y servo stage of the bolt-tightening shaft: per axis a position loop with velocity and acceleration limits (v_cmd = sign(e) min(v_max, kp |e|, braking curve of a_max)), integrated with fixed sub-steps of at most substep_s inside each communication step. x0_mm/y0_mm are applied when initialisation ends; a setpoint not set before then defaults to the initial position."
  author="bolttwin"
  version="1.0"
  generationTool="bolttwin fmus/build.py"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">

  <CoSimulation
    modelIdentifier="ServoXY"
    canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="servo_xy.c"/>
      <File name="fmi2_skeleton.c"/>
    </SourceFiles>
  </CoSimulation>

  <UnitDefinitions>
    <Unit name="mm"><BaseUnit m="1" factor="0.001"/></Unit>
    <Unit name="mm/s"><BaseUnit m="1" s="-1" factor="0.001"/></Unit>
    <Unit name="mm/s2"><BaseUnit m="1" s="-2" factor="0.001"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="1/s"><BaseUnit s="-1"/></Unit>
  </UnitDefinitions>

  <LogCategories>
    <Category name="logEvents" description="Life-cycle events (debug; needs loggingOn)"/>
    <Category name="logStatusError" description="Errors; always reported"/>
  </LogCategories>

  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.001"/>

  <ModelVariables>
    <!-- 1 --><ScalarVariable name="kp_per_s" valueReference="0" causality="parameter" variability="fixed" initial="exact" description="Position-loop gain">
      <Real unit="1/s" min="0" start="60"/>
    </ScalarVariable>
    <!-- 2 --><ScalarVariable name="v_max_mm_s" valueReference="1" causality="parameter" variability="fixed" initial="exact" description="Velocity limit per axis">
      <Real unit="mm/s" min="0" start="20"/>
    </ScalarVariable>
    <!-- 3 --><ScalarVariable name="a_max_mm_s2" valueReference="2" causality="parameter" variability="fixed" initial="exact" description="Acceleration limit per axis">
      <Real unit="mm/s2" min="0" start="500"/>
    </ScalarVariable>
    <!-- 4 --><ScalarVariable name="substep_s" valueReference="3" causality="parameter" variability="fixed" initial="exact" description="Largest internal integration sub-step">
      <Real unit="s" min="0" start="1e-4"/>
    </ScalarVariable>
    <!-- 5 --><ScalarVariable name="x0_mm" valueReference="4" causality="parameter" variability="fixed" initial="exact" description="Initial x position (at rest)">
      <Real unit="mm" start="0"/>
    </ScalarVariable>
    <!-- 6 --><ScalarVariable name="y0_mm" valueReference="5" causality="parameter" variability="fixed" initial="exact" description="Initial y position (at rest)">
      <Real unit="mm" start="0"/>
    </ScalarVariable>
    <!-- 7 --><ScalarVariable name="x_set_mm" valueReference="6" causality="input" variability="continuous" description="x position setpoint; defaults to x0_mm when not set before initialisation ends">
      <Real unit="mm" start="0"/>
    </ScalarVariable>
    <!-- 8 --><ScalarVariable name="y_set_mm" valueReference="7" causality="input" variability="continuous" description="y position setpoint; defaults to y0_mm when not set before initialisation ends">
      <Real unit="mm" start="0"/>
    </ScalarVariable>
    <!-- 9 --><ScalarVariable name="x_mm" valueReference="8" causality="output" variability="continuous" initial="calculated" description="x position">
      <Real unit="mm"/>
    </ScalarVariable>
    <!-- 10 --><ScalarVariable name="y_mm" valueReference="9" causality="output" variability="continuous" initial="calculated" description="y position">
      <Real unit="mm"/>
    </ScalarVariable>
    <!-- 11 --><ScalarVariable name="vx_mm_s" valueReference="10" causality="output" variability="continuous" initial="calculated" description="x velocity">
      <Real unit="mm/s"/>
    </ScalarVariable>
    <!-- 12 --><ScalarVariable name="vy_mm_s" valueReference="11" causality="output" variability="continuous" initial="calculated" description="y velocity">
      <Real unit="mm/s"/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <!-- No direct feedthrough: the outputs depend on the state only. -->
    <Outputs>
      <Unknown index="9" dependencies=""/>
      <Unknown index="10" dependencies=""/>
      <Unknown index="11" dependencies=""/>
      <Unknown index="12" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="9" dependencies="5"/>
      <Unknown index="10" dependencies="6"/>
      <Unknown index="11" dependencies=""/>
      <Unknown index="12" dependencies=""/>
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
