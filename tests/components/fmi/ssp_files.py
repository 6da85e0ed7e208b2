"""SSP archives for the tests: system structure descriptions of two van der Pol FMUs
wired through a linear transformation, with their parameter sets."""

from __future__ import annotations

import zipfile
from pathlib import Path

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"


def make_ssd(body: str, *, units: str = "", experiment: str =
         '<ssd:DefaultExperiment startTime="0" stopTime="2"/>') -> str:
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n'
            f'<ssd:SystemStructureDescription xmlns:ssd="{SSD}" xmlns:ssc="{SSC}" '
            f'xmlns:ssv="{SSV}" version="1.0" name="two">{body}{units}{experiment}'
            f'</ssd:SystemStructureDescription>')


def make_component(name: str, connectors: str, bindings: str = "") -> str:
    return (f'<ssd:Component name="{name}" type="application/x-fmu-sharedlibrary" '
            f'source="resources/vdp.fmu"><ssd:Connectors>{connectors}</ssd:Connectors>'
            f'{bindings}</ssd:Component>')


A_CONNECTORS = ('<ssd:Connector name="x0" kind="output"><ssc:Real unit="{ua}"/></ssd:Connector>'
                '<ssd:Connector name="x1" kind="output"/>')
B_CONNECTORS = ('<ssd:Connector name="f" kind="input"><ssc:Real unit="{ub}"/></ssd:Connector>'
                '<ssd:Connector name="x0" kind="output"/><ssd:Connector name="x1" kind="output"/>')
B_BINDING = ('<ssd:ParameterBindings><ssd:ParameterBinding source="resources/b.ssv"/>'
             '</ssd:ParameterBindings>')
TRANSFORM = '<ssc:LinearTransformation factor="0.5" offset="0.25"/>'
PARAMS = (f'<?xml version="1.0"?><ssv:ParameterSet xmlns:ssv="{SSV}" version="1.0" name="b">'
          f'<ssv:Parameters><ssv:Parameter name="mu"><ssv:Real value="2.5"/></ssv:Parameter>'
          f'<ssv:Parameter name="x00"><ssv:Real value="0.5"/></ssv:Parameter>'
          f'</ssv:Parameters></ssv:ParameterSet>')


def make_system(connection_body: str = TRANSFORM, ua: str = "m", ub: str = "m",
            extra_elements: str = "", units: str = "", params: str = PARAMS,
            conn_attrs: str = "", experiment=None) -> tuple[str, str]:
    # x00 is not a variable of vdp: PARAMS without it is the valid set
    body = (f'<ssd:System name="two"><ssd:Elements>'
            f'{make_component("A", A_CONNECTORS.format(ua=ua))}'
            f'{make_component("B", B_CONNECTORS.format(ub=ub), B_BINDING)}{extra_elements}'
            f'</ssd:Elements><ssd:Connections>'
            f'<ssd:Connection startElement="A" startConnector="x0" endElement="B" '
            f'endConnector="f"{conn_attrs}>{connection_body}</ssd:Connection>'
            f'</ssd:Connections></ssd:System>')
    kw = {} if experiment is None else {"experiment": experiment}
    return make_ssd(body, units=units, **kw), params


VALID_PARAMS = PARAMS.replace('<ssv:Parameter name="x00"><ssv:Real value="0.5"/>'
                              '</ssv:Parameter>', "")


def pack_ssp(path: Path, vdp: Path, ssd: str, ssv: str = VALID_PARAMS) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.write(vdp, "resources/vdp.fmu")
        z.writestr("resources/b.ssv", ssv)
    return path
