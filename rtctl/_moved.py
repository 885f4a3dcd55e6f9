"""Old import paths of modules moved by the layout change of release 0.2 (one release only).

``import rtctl.control.epsac`` still works, with a ``DeprecationWarning`` naming the new path:
the finder below, installed by ``rtctl/__init__.py``, answers an old name with the module now
at the new one (a name whose module was split answers with a view of its parts). Update the
imports; this table goes with the next release.
"""

from __future__ import annotations

import importlib
import sys
import types
from importlib.machinery import ModuleSpec

MOVED: dict[str, str | tuple[str, ...]] = {
    "rtctl.runtime.clock": "rtctl.platform.clock",
    "rtctl.runtime.rt_os": "rtctl.platform.rt_os",
    "drivers.base": "rtctl.runtime.driver",
    "rtctl.control.polynomial": "rtctl.control.models.polynomial",
    "rtctl.control.iomodel": "rtctl.control.models.iomodel",
    "rtctl.control.realisation": "rtctl.control.models.realisation",
    "rtctl.control.nonlinear_model": "rtctl.control.models.nonlinear_model",
    "rtctl.control.mimo_model": "rtctl.control.models.mimo_model",
    "rtctl.control.identify": "rtctl.control.models.zoh",
    "rtctl.control.epsac": "rtctl.control.linear.epsac",
    "rtctl.control.epsac_maps": "rtctl.control.linear.epsac_maps",
    "rtctl.control.epsac_reference": "rtctl.control.linear.epsac_reference",
    "rtctl.control.ssmpc": "rtctl.control.linear.ssmpc",
    "rtctl.control.diophantine": ("rtctl.control.linear.diophantine", "rtctl.control.linear.diophantine_mimo", "rtctl.control.models.polynomial_matrix"),
    "rtctl.control.pampc": "rtctl.control.linear.pampc",
    "rtctl.control.frequency": "rtctl.control.linear.frequency",
    "rtctl.control.frequency_plots": "rtctl.control.linear.frequency_plots",
    "rtctl.control.pid": "rtctl.control.linear.pid",
    "rtctl.control.mpqp": "rtctl.control.explicit.mpqp",
    "rtctl.control.explicit_table": ("rtctl.control.explicit.table", "rtctl.control.explicit.build"),
    "rtctl.control.table_eval": "rtctl.control.explicit.evaluate",
    "rtctl.control.table_plan": "rtctl.control.explicit.plan",
    "rtctl.control.table_codegen": "rtctl.control.explicit.codegen",
    "rtctl.control.table_cbuild": "rtctl.control.explicit.cbuild",
    "rtctl.control.table_check": "rtctl.control.explicit.check",
    "rtctl.control.table_adapter": "rtctl.control.explicit.adapter",
    "rtctl.control.codegen_options": "rtctl.control.explicit.codegen_options",
    "rtctl.control.nepsac": "rtctl.control.nonlinear.nepsac",
    "rtctl.control.plantwide": "rtctl.control.distributed.plantwide",
    "rtctl.control.dnmpc": "rtctl.control.distributed.dnmpc",
    "rtctl.control.cnmpc": "rtctl.control.distributed.cnmpc",
    "rtctl.control.drls": "rtctl.control.distributed.drls",
    "rtctl.control.config_checks": "rtctl.control.distributed.config_checks",
    "rtctl.control.sysid": "rtctl.control.ident.sysid",
    "rtctl.control.poly_narx": "rtctl.control.ident.poly_narx",
    "rtctl.control.clutch_reference": "rtctl.apps.clutch.reference",
    "rtctl.control.engagement": "rtctl.apps.clutch.engagement",
    "rtctl.control.learning": "rtctl.apps.clutch.learning",
    "rtctl.control.sum_ratio_pid": "rtctl.apps.hydrostat.sum_ratio_pid",
    "rtctl.tasklib.clutch_fill": "rtctl.apps.clutch.fill",
    "rtctl.tasklib.clutch_sequencer": "rtctl.apps.clutch.sequencer",
    "rtctl.tasklib.clutch_signals": "rtctl.apps.clutch.signals",
    "rtctl.tasklib.clutch_slip": "rtctl.apps.clutch.slip",
    "rtctl.tasklib.learning_supervisor": "rtctl.apps.clutch.supervisor",
    "rtctl.tasklib.hydrostat_tasks": "rtctl.apps.hydrostat.tasks",
    "rtctl.clutch_id": "rtctl.apps.clutch.identification",
    "rtctl.clutch_metrics": "rtctl.apps.clutch.metrics",
    "rtctl.clutch_scenarios": "rtctl.apps.clutch.scenarios",
    "rtctl.identify_cli": "rtctl.apps.clutch.identify_cli",
    "rtctl.campaign.metrics.clutch": "rtctl.apps.clutch.campaign_metrics",
    "rtctl.reproduce.clutch_2l": "rtctl.apps.clutch.reproduce_2l",
    "rtctl.reproduce.clutch_fill_certify": "rtctl.apps.clutch.reproduce_fill_certify",
    "rtctl.reproduce.hydrostat_dnmpc": "rtctl.apps.hydrostat.reproduce_dnmpc",
    "rtctl.reproduce.hydrostat_openloop": "rtctl.apps.hydrostat.reproduce_openloop",
    "rtctl.reproduce.hydrostat_plots": "rtctl.apps.hydrostat.plots",
    "rtctl.reproduce.hydrostat_scaling": "rtctl.apps.hydrostat.scaling",
    "rtctl.scenario": "rtctl.rig.scenario",
    "rtctl.run": "rtctl.rig.run",
    "rtctl.can_rig": "rtctl.rig.can_rig",
    "rtctl.can_nodes": "rtctl.rig.nodes",
    "rtctl.can_cli": "rtctl.rig.bus_cli",
    "rtctl.can_report": "rtctl.rig.can_report",
    "rtctl.emit_cli": "rtctl.certify.emit_cli",
}


class _SplitModule(types.ModuleType):
    """An old module that was split: attributes are looked up in each new module in turn."""

    def __init__(self, name: str, parts: tuple[str, ...]):
        super().__init__(name)
        self.__rtctl_parts__ = parts

    def __getattr__(self, attr: str):
        for part in self.__rtctl_parts__:
            mod = importlib.import_module(part)
            if hasattr(mod, attr):
                return getattr(mod, attr)
        raise AttributeError(f"module {self.__name__!r} (moved to {', '.join(self.__rtctl_parts__)}) has no attribute {attr!r}")


class _MovedLoader:
    """Loads an old name as the module at its new path (a loader of the import protocol)."""

    def __init__(self, new: str | tuple[str, ...]):
        self.new = new

    def create_module(self, spec):
        if isinstance(self.new, tuple):
            return _SplitModule(spec.name, self.new)
        return importlib.import_module(self.new)

    def exec_module(self, module) -> None:
        pass


class MovedFinder:
    """Maps the old names of :data:`MOVED` to their new modules."""

    def find_spec(self, fullname, path=None, target=None):
        new = MOVED.get(fullname)
        if new is None:
            return None
        where = new if isinstance(new, str) else " + ".join(new)
        import warnings

        warnings.warn(f"{fullname} moved to {where}; the old name goes with the next release",
                      DeprecationWarning, stacklevel=3)
        return ModuleSpec(fullname, _MovedLoader(new))


def install() -> None:
    if not any(isinstance(f, MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(MovedFinder())
