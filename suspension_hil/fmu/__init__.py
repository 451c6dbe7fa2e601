"""Plants as FMUs: a vehicle FMU in the plant's place (`vehicle`), stepped in real time with
FMPy (`model`), and the project's own quarter car built as one (`build`, `hil export-fmu`)."""
