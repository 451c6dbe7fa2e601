/* The FMI 2.0 functions these FMUs do not support: present, so that any importer
 * finds every symbol, and answering fmi2Error (3). No header: each is only a symbol. */
#define UNSUPPORTED(name) int name() { return 3; }
UNSUPPORTED(fmi2GetString) UNSUPPORTED(fmi2SetString)
UNSUPPORTED(fmi2GetFMUstate) UNSUPPORTED(fmi2SetFMUstate) UNSUPPORTED(fmi2FreeFMUstate)
UNSUPPORTED(fmi2SerializedFMUstateSize) UNSUPPORTED(fmi2SerializeFMUstate)
UNSUPPORTED(fmi2DeSerializeFMUstate) UNSUPPORTED(fmi2GetDirectionalDerivative)
UNSUPPORTED(fmi2SetRealInputDerivatives) UNSUPPORTED(fmi2GetRealOutputDerivatives)
