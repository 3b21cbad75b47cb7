/* Generated from fmus/lifecycle.py (python -m fmus.lifecycle): do not edit. */
#ifndef CMGSIM_FMI2_LIFECYCLE_H
#define CMGSIM_FMI2_LIFECYCLE_H

#define STATE_INSTANTIATED 1u
#define STATE_INITIALIZATION_MODE 2u
#define STATE_STEP_COMPLETE 4u
#define STATE_STEP_FAILED 8u
#define STATE_TERMINATED 16u
#define STATE_ERROR 32u
#define STATE_FATAL 64u

#define N_STATES 7
static const char *const STATE_NAMES[N_STATES] = {"instantiated", "initialization mode", "step complete", "step failed", "terminated", "error", "fatal"};

#define ALLOWED_fmi2SetDebugLogging 63u /* instantiated, initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2FreeInstance 63u /* instantiated, initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2SetupExperiment 1u /* instantiated */
#define ALLOWED_fmi2EnterInitializationMode 1u /* instantiated */
#define ALLOWED_fmi2ExitInitializationMode 2u /* initialization mode */
#define ALLOWED_fmi2Terminate 12u /* step complete, step failed */
#define ALLOWED_fmi2Reset 63u /* instantiated, initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2GetReal 62u /* initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2GetInteger 62u /* initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2GetBoolean 62u /* initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2GetString 62u /* initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2SetReal 7u /* instantiated, initialization mode, step complete */
#define ALLOWED_fmi2SetInteger 7u /* instantiated, initialization mode, step complete */
#define ALLOWED_fmi2SetBoolean 7u /* instantiated, initialization mode, step complete */
#define ALLOWED_fmi2SetString 7u /* instantiated, initialization mode, step complete */
#define ALLOWED_fmi2GetFMUstate 63u /* instantiated, initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2SetFMUstate 63u /* instantiated, initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2FreeFMUstate 63u /* instantiated, initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2SerializedFMUstateSize 63u /* instantiated, initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2SerializeFMUstate 63u /* instantiated, initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2DeSerializeFMUstate 63u /* instantiated, initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2GetDirectionalDerivative 62u /* initialization mode, step complete, step failed, terminated, error */
#define ALLOWED_fmi2SetRealInputDerivatives 7u /* instantiated, initialization mode, step complete */
#define ALLOWED_fmi2GetRealOutputDerivatives 60u /* step complete, step failed, terminated, error */
#define ALLOWED_fmi2DoStep 4u /* step complete */
#define ALLOWED_fmi2CancelStep 0u /* none */
#define ALLOWED_fmi2GetStatus 28u /* step complete, step failed, terminated */
#define ALLOWED_fmi2GetRealStatus 28u /* step complete, step failed, terminated */
#define ALLOWED_fmi2GetIntegerStatus 28u /* step complete, step failed, terminated */
#define ALLOWED_fmi2GetBooleanStatus 28u /* step complete, step failed, terminated */
#define ALLOWED_fmi2GetStringStatus 28u /* step complete, step failed, terminated */

#define REFUSED_CATEGORY "logRefused"
#define STATE_MAGIC "cmgsim-fmu-state"
#define STATE_FORMAT 1
#define STATE_HEADER_MAX 512

#endif
