<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="Faulty"
  guid="{82bf6b2f-4313-4f3f-886b-03ee6414d874}"
  description="Fault injection for tests: y is a sample-and-hold of u, until fmi2DoStep at a communication point t &gt;= fault_time_s does what fault_kind says: 0 none, 1 return fmi2Discard (step not taken), 2 return fmi2Error (Error state), 3 return fmi2OK with y = NaN, 4 return fmi2Fatal (Fatal state), 5 abort() the process. Every injected fault is logged."
  author="bolttwin"
  version="1.0"
  generationTool="bolttwin fmus/build.py"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">

  <CoSimulation
    modelIdentifier="Faulty"
    canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="false"
    providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="faulty.c"/>
      <File name="fmi2_skeleton.c"/>
    </SourceFiles>
  </CoSimulation>

  <UnitDefinitions>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>

  <LogCategories>
    <Category name="logEvents" description="Life-cycle events (debug; needs loggingOn)"/>
    <Category name="logStatusWarning" description="Injected NaN output; always reported"/>
    <Category name="logStatusDiscard" description="Injected fmi2Discard; always reported"/>
    <Category name="logStatusError" description="Injected fmi2Error and rejected calls; always reported"/>
    <Category name="logStatusFatal" description="Injected fmi2Fatal and abort(); always reported"/>
  </LogCategories>

  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.01"/>

  <ModelVariables>
    <!-- 1 --><ScalarVariable name="fault_time_s" valueReference="0" causality="parameter" variability="fixed" initial="exact" description="Communication point from which every fmi2DoStep injects the fault (1e9 s: never)">
      <Real unit="s" start="1e9"/>
    </ScalarVariable>
    <!-- 2 --><ScalarVariable name="fault_kind" valueReference="0" causality="parameter" variability="fixed" initial="exact" description="0 none, 1 fmi2Discard, 2 fmi2Error, 3 NaN output, 4 fmi2Fatal, 5 abort()">
      <Integer min="0" max="5" start="0"/>
    </ScalarVariable>
    <!-- 3 --><ScalarVariable name="u" valueReference="1" causality="input" variability="continuous" description="Input, sampled by each fmi2DoStep">
      <Real start="0"/>
    </ScalarVariable>
    <!-- 4 --><ScalarVariable name="y" valueReference="2" causality="output" variability="continuous" initial="calculated" description="u as of the last fmi2DoStep (u at initialisation before the first step); NaN after fault 3">
      <Real/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <!-- No direct feedthrough: y changes only in fmi2DoStep. -->
    <Outputs>
      <Unknown index="4" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="4" dependencies="3"/>
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
