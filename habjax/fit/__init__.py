"""Fitting habjax's vertical-motion parameters to flown balloon tracks.

The package, one idea per module:

* :mod:`habjax.fit.data`: a flight prepared for fitting (track, launch facts, phases)
  and the loaders;
* :mod:`habjax.fit.segments`: the fit's settings and the multiple-shooting segments;
* :mod:`habjax.fit.shooting`: the segments flown (engine runs from observed states,
  vmapped) and the vehicle the fit's values make;
* :mod:`habjax.fit.problem`: the parameters (leaves of the engine's vehicle, selected
  by the models' ``fit_bounds`` and split off by ``eqx.partition``) and the
  robust loss (see its docstring for the method);
* :mod:`habjax.fit.optimise`: L-BFGS-B on the jitted value-and-grad, the Laplace
  uncertainty, :class:`FitResult`;
* :mod:`habjax.fit.report`: residual tables, reference Cds, the vehicle for a new
  flight, effective constant Cd / CdA.

The command line, ``habjax fit``, is :mod:`habjax.cli.fit`.

Float64 is required (``jax.config.update("jax_enable_x64", True)`` before use).
"""

from habjax.drag import crisis_cd
from habjax.fit.data import (
    FlightData,
    LaunchFacts,
    flight_data,
    load_eoss_flight,
    load_eoss_flights,
    load_facts_flights,
    load_flight,
    read_launch_facts,
)
from habjax.fit.optimise import FitResult, fit_flights
from habjax.fit.problem import FitProblem, fit_spec, huber
from habjax.fit.report import (
    REFERENCE_CDS,
    effective_constant_cd,
    effective_constant_cda,
    format_table,
    prediction_values,
    rms_table,
    steady_ascent_time_s,
)
from habjax.fit.segments import CD_MODELS, CDA_MODELS, FitSettings, Segments, build_segments
from habjax.fit.shooting import (
    CDA_ALTITUDE_SCALE_M,
    CRISIS_NAMES,
    ascent_law,
    base_params,
    burst_diameter_at,
    fitted_vehicle,
    parachute_cda_at,
    segment_start,
    simulate_segments,
    steady_vz,
)

__all__ = [
    "CD_MODELS",
    "CDA_MODELS",
    "CDA_ALTITUDE_SCALE_M",
    "CRISIS_NAMES",
    "REFERENCE_CDS",
    "crisis_cd",
    "ascent_law",
    "fitted_vehicle",
    "fit_spec",
    "parachute_cda_at",
    "burst_diameter_at",
    "huber",
    "FlightData",
    "LaunchFacts",
    "load_flight",
    "load_facts_flights",
    "read_launch_facts",
    "flight_data",
    "load_eoss_flight",
    "load_eoss_flights",
    "steady_vz",
    "segment_start",
    "FitSettings",
    "Segments",
    "build_segments",
    "base_params",
    "simulate_segments",
    "FitProblem",
    "FitResult",
    "fit_flights",
    "rms_table",
    "prediction_values",
    "format_table",
    "steady_ascent_time_s",
    "effective_constant_cd",
    "effective_constant_cda",
]
