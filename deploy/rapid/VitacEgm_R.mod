MODULE VitacEgm_R
    !===========================================================================
    ! vitac-tracing: EGM joint mode for YuMi's RIGHT arm. Load into task T_ROB_R.
    ! (VitacEgm_L.mod is the same module for T_ROB_L; tests/test_rapid_side.py
    ! checks the two differ only in the arm letter, and that every name and port
    ! runtime/robots/egm.py uses is here.)
    !
    ! What runtime/robots/egm.py (EgmRobot) expects from this side:
    ! - EGM feedback every 4 ms (250 Hz) to the UdpUc device "ROB_R" (SIO.cfg:
    !   remote address = the Jetson, remote port 6512 = EgmConfig().ports["right"]);
    ! - joint mode: ABB axes 1-6 in EgmSensor.joints and physical axis 7 in
    !   externalJoints[0], all in degrees -> \J1..\J6 and \J7 below;
    ! - when the stream stops the arm holds (EGM_STOP_HOLD) and EGM restarts, so
    !   the next run finds feedback again without anyone touching the FlexPendant;
    ! - a global `num gripper_target` [mm] in this task, written over RWS
    !   (RAPID/T_ROB_R/gripper_target), which a timer trap applies to the
    !   SmartGripper with g_MoveTo.
    !
    ! RobotWare options: Externally Guided Motion (689-1) for the EGM
    ! instructions; the YuMi SmartGripper (its RAPID API g_Init, g_MoveTo,
    ! g_IsCalibrated comes with the SmartGripper add-in of the YuMi system).
    ! Replace the task's factory MainModule (its empty `main`) by this module:
    ! two `main` routines in one task do not load.
    !
    ! Signatures written from ABB's EGM application manual (3HAC073318) as
    ! remembered, cross-read against public YuMi EGM modules; the points not
    ! verified on a controller are marked "UNVERIFIED".
    !===========================================================================

    !---- names and settings the driver relies on ------------------------------
    ! The task this file belongs in (main refuses to run anywhere else).
    LOCAL CONST string VITAC_TASK := "T_ROB_R";
    ! UdpUc device (SIO.cfg, Communication > Transmission Protocol, Type UDPUC).
    LOCAL CONST string EGM_DEVICE := "ROB_R";
    ! EGM configuration (Motion > External Motion Interface Data); "default"
    ! exists on every system with the EGM option.
    LOCAL CONST string EGM_CONFIG := "default";
    ! EGM sample time [ms]: EgmConfig().servo_period_s = 0.004 s.
    LOCAL CONST num EGM_SAMPLE_MS := 4;
    ! No sensor message for this long ends EGMRunJoint with ERR_UDPUC_COMM [s].
    ! The arm has held at the last target since the stream stopped (the driver
    ! itself faults after feedback_timeout_s = 0.05 s); 1 s = ABB's default and
    ! what docs/controller.md quotes. UNVERIFIED: whether the last speed_ref
    ! the driver sent keeps acting until the timeout (the driver sends a
    ! feed-forward velocity): keep it short.
    LOCAL CONST num EGM_COMM_TIMEOUT_S := 1;
    ! Convergence band per joint [deg]. EGMRunJoint would end after the joints
    ! stay inside it for EGM_COND_TIME_S; that time is longer than any session,
    ! so in practice EGM ends only by a communication timeout or a stop.
    LOCAL CONST egm_minmax EGM_CONVERGENCE := [-0.1, 0.1];
    LOCAL CONST num EGM_COND_TIME_S := 1000000;
    ! Largest speed [deg/s] EGM may add to follow the stream: above what the
    ! driver ever streams (its per-command clip = rated speed x 1.05: 189 deg/s
    ! on axes 1, 2, 7, 3; Ruckig streams at velocity_scale 0.6 x 400 = 240 deg/s
    ! at most on axes 4-6), so the stream is never bent; the controller's own
    ! speed supervision still applies.
    LOCAL CONST num EGM_MAX_SPEED_DEV := 250;
    ! Ramp-in of the corrections at each (re)start [s]; position gain 1 = the
    ! commanded positions are followed as sent.
    LOCAL CONST num EGM_RAMP_IN_S := 0.05;
    LOCAL CONST num EGM_POS_GAIN := 1;

    !---- SmartGripper ---------------------------------------------------------
    ! Finger opening target [mm], written over RWS by EgmRobot.command_grippers
    ! (opening [m] x 1e3, clipped to 0..25 mm). TASK PERS: a plain PERS of the
    ! same name in both motion tasks would be ONE variable shared by the two
    ! (both grippers would follow the last write). Global (not LOCAL) so
    ! RWS finds it as RAPID/T_ROB_R/gripper_target without a module name.
    TASK PERS num gripper_target := 0;
    ! The SmartGripper's travel [mm] (the driver clips to 0.025 m).
    LOCAL CONST num GRIPPER_MAX_MM := 25;
    ! A new target closer than this to the last one sent is not re-sent [mm].
    LOCAL CONST num GRIPPER_DEADBAND_MM := 0.2;
    ! How often the trap looks at gripper_target [s]. 0.1 s is the shortest
    ! period RAPID allows a cyclic ITimer (0.01 s only with \Single), so a new
    ! target reaches the fingers within 0.1 s (the policy commands at 30 Hz;
    ! the fingers move at most 25 mm/s). UNVERIFIED alternative with no delay:
    ! IPers gripper_target (an interrupt on every write), if RobotWare accepts
    ! IPers on a TASK PERS.
    LOCAL CONST num GRIPPER_POLL_S := 0.1;
    ! Read-only counters for `vitac robot check` / the operator (over RWS).
    TASK PERS num egm_restarts := 0;
    TASK PERS num gripper_errors := 0;

    ! Tool and load EGM plans with: SmartGripper with servo fingers (TCP
    ! between the finger pads, 114.2 mm; mass 0.230 kg with standard fingers,
    ! from the SmartGripper product manual). ADD THE TACTILE SENSOR'S MASS
    ! (weigh it, or run LoadIdentify): a wrong load degrades EGM tracking.
    TASK PERS tooldata vitac_tool := [TRUE, [[0, 0, 114.2], [1, 0, 0, 0]],
        [0.230, [8.2, 11.7, 52.0], [1, 0, 0, 0], 0.00021, 0.00024, 0.00009]];

    LOCAL VAR egmident egm_id;
    LOCAL VAR intnum gripper_timer;
    LOCAL VAR num gripper_sent := -1;

    PROC main()
        IF GetTaskName() <> VITAC_TASK THEN
            ErrWrite "vitac: wrong task", "VitacEgm_R.mod belongs in " + VITAC_TASK + ", not " + GetTaskName();
            EXIT;
        ENDIF
        vitac_gripper_init;
        WHILE TRUE DO
            vitac_run_egm;
            ! EGM ended (stream stopped): the arm holds; start again at once so
            ! feedback resumes for the next run.
            WaitTime 0.05;
        ENDWHILE
    ENDPROC

    ! One EGM session: from setup to the end of the stream.
    PROC vitac_run_egm()
        EGMReset egm_id;
        EGMGetId egm_id;
        ! Joint mode on this task's arm (mechanical unit ROB_R) through the
        ! UdpUc device; \CommTimeout [s].
        EGMSetupUC ROB_R, egm_id, EGM_CONFIG, EGM_DEVICE \Joint \CommTimeout:=EGM_COMM_TIMEOUT_S;
        ! \J7: YuMi's 7th axis (the third physical joint), which EGM carries in
        ! externalJoints[0] (egm.py EGM_EXTERNAL_AXIS). \SampleRate [ms].
        ! UNVERIFIED: \MaxPosDeviation / \LpFilter are left at the EGM
        ! configuration's values (no extra filtering: it would add lag).
        EGMActJoint egm_id \Tool:=vitac_tool \WObj:=wobj0
            \J1:=EGM_CONVERGENCE \J2:=EGM_CONVERGENCE \J3:=EGM_CONVERGENCE
            \J4:=EGM_CONVERGENCE \J5:=EGM_CONVERGENCE \J6:=EGM_CONVERGENCE
            \J7:=EGM_CONVERGENCE
            \SampleRate:=EGM_SAMPLE_MS \MaxSpeedDeviation:=EGM_MAX_SPEED_DEV;
        ! Follow the stream on all seven axes; on a stop the arm holds where it
        ! is (EGM_STOP_HOLD, never a ramp back to the start position).
        EGMRunJoint egm_id, EGM_STOP_HOLD \J1 \J2 \J3 \J4 \J5 \J6 \J7
            \CondTime:=EGM_COND_TIME_S \RampInTime:=EGM_RAMP_IN_S \PosCorrGain:=EGM_POS_GAIN;
    ERROR
        IF ERRNO = ERR_UDPUC_COMM THEN
            ! No sensor message for EGM_COMM_TIMEOUT_S: the Jetson stopped
            ! streaming (end of a run, daemon stopped, cable). Hold and restart.
            egm_restarts := egm_restarts + 1;
            TRYNEXT;
        ENDIF
        ! Anything else (motion supervision, joint out of range, EGM setup
        ! refused) stops the program: the operator must look (docs/robot-bringup.md).
        RAISE;
    ENDPROC

    ! Calibrate the SmartGripper once and start the trap that applies
    ! gripper_target. RobOS() is FALSE on a virtual controller, which does not
    ! simulate the gripper (the module then runs EGM only).
    PROC vitac_gripper_init()
        IF RobOS() THEN
            IF NOT g_IsCalibrated() THEN
                ! Closes and opens the fingers: keep them free of the object.
                g_Init \Calibrate;
            ENDIF
        ENDIF
        gripper_sent := -1;
        IDelete gripper_timer;
        CONNECT gripper_timer WITH vitac_gripper_trap;
        ! A cyclic timer, not IPers: this trap runs while EGMRunJoint is
        ! executing (interrupts are served during motion instructions).
        ITimer GRIPPER_POLL_S, gripper_timer;
    ENDPROC

    ! Move the fingers to gripper_target [mm] without waiting (\NoWait: the
    ! trap must return at once; a newer target overrides a move under way).
    ! g_MoveTo is a position move: to hold an object the target should be the
    ! object's thickness, as the demonstrations recorded (EgmConfig
    ! gripper_assumed_m); g_GripIn \holdForce is the SmartGripper's force grip.
    TRAP vitac_gripper_trap
        VAR num target;

        target := gripper_target;
        IF target < 0 target := 0;
        IF target > GRIPPER_MAX_MM target := GRIPPER_MAX_MM;
        IF Abs(target - gripper_sent) >= GRIPPER_DEADBAND_MM THEN
            IF RobOS() THEN
                IF g_IsCalibrated() THEN
                    g_MoveTo target \NoWait;
                ENDIF
            ENDIF
            gripper_sent := target;
        ENDIF
    ERROR
        ! A gripper fault must not stop the arm's EGM session: count it (RWS
        ! reads gripper_errors) and retry at the next tick.
        gripper_errors := gripper_errors + 1;
        gripper_sent := -1;
        TRYNEXT;
    ENDTRAP
ENDMODULE
