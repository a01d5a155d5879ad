"""De-identification of DICOM headers (after the DICOM PS3.15 Annex E basic profile).

``deidentify_dataset(ds)`` returns a copy of a ``pydicom.Dataset`` with the
identifying attributes handled:

* ``X`` removed: names, IDs, birth data, addresses, telephone numbers,
  institution, physicians, operators, device serial numbers, accession and
  study numbers, free-text comments and descriptions that may hold names;
* ``D``/``U`` replaced: UIDs are replaced by new UIDs derived from a salted hash
  of the old one (so slices of one series stay one series, but the original
  UIDs cannot be read back);
* catch-alls: every person-name (``PN``), date (``DA``), date-time (``DT``) and
  time (``TM``) element anywhere (also inside sequences), every private
  (odd-group) element, and every other UID except class/transfer-syntax UIDs.

``HANDLED_TAGS`` lists the explicitly handled attributes as
``(tag, keyword, action)``. ``pseudonym(value)`` gives a stable pseudonymous id
(salted SHA-256) for a patient, so that the project can recognise the same
patient again without storing who it is.
"""
from __future__ import annotations

import hashlib
import logging
import re
import secrets
from pathlib import Path

from laa_core import env
from laa_core.system import UserFolderError, user_dir

log = logging.getLogger(__name__)

#: The salt of this process when the per-user salt file cannot be written or read: random, so
#: that a pseudonym is never the hash of the bare ID (a fixed fallback, public in this source,
#: would let anyone recover an MRN by hashing candidate MRNs). Made once per process, so the
#: slices of one series still get one series UID within a session.
_SESSION_SALT: str | None = None

#: (tag, keyword, action): X remove, U replace UID, Z empty. After PS3.15 Table E.1-1.
HANDLED_TAGS: tuple[tuple[int, str, str], ...] = (
    (0x00080012, "InstanceCreationDate", "X"),
    (0x00080013, "InstanceCreationTime", "X"),
    (0x00080014, "InstanceCreatorUID", "U"),
    (0x00080018, "SOPInstanceUID", "U"),
    (0x00080020, "StudyDate", "X"),
    (0x00080021, "SeriesDate", "X"),
    (0x00080022, "AcquisitionDate", "X"),
    (0x00080023, "ContentDate", "X"),
    (0x0008002A, "AcquisitionDateTime", "X"),
    (0x00080030, "StudyTime", "X"),
    (0x00080031, "SeriesTime", "X"),
    (0x00080032, "AcquisitionTime", "X"),
    (0x00080033, "ContentTime", "X"),
    (0x00080050, "AccessionNumber", "X"),
    (0x00080080, "InstitutionName", "X"),
    (0x00080081, "InstitutionAddress", "X"),
    (0x00080082, "InstitutionCodeSequence", "X"),
    (0x00080090, "ReferringPhysicianName", "X"),
    (0x00080092, "ReferringPhysicianAddress", "X"),
    (0x00080094, "ReferringPhysicianTelephoneNumbers", "X"),
    (0x00080096, "ReferringPhysicianIdentificationSequence", "X"),
    (0x0008009C, "ConsultingPhysicianName", "X"),
    (0x00080201, "TimezoneOffsetFromUTC", "X"),
    (0x00081010, "StationName", "X"),
    (0x00081030, "StudyDescription", "X"),
    (0x0008103E, "SeriesDescription", "X"),
    (0x00081040, "InstitutionalDepartmentName", "X"),
    (0x00081048, "PhysiciansOfRecord", "X"),
    (0x00081049, "PhysiciansOfRecordIdentificationSequence", "X"),
    (0x00081050, "PerformingPhysicianName", "X"),
    (0x00081052, "PerformingPhysicianIdentificationSequence", "X"),
    (0x00081060, "NameOfPhysiciansReadingStudy", "X"),
    (0x00081062, "PhysiciansReadingStudyIdentificationSequence", "X"),
    (0x00081070, "OperatorsName", "X"),
    (0x00081072, "OperatorIdentificationSequence", "X"),
    (0x00081080, "AdmittingDiagnosesDescription", "X"),
    (0x00081110, "ReferencedStudySequence", "X"),
    (0x00081111, "ReferencedPerformedProcedureStepSequence", "X"),
    (0x00081120, "ReferencedPatientSequence", "X"),
    (0x00081140, "ReferencedImageSequence", "X"),
    (0x00081155, "ReferencedSOPInstanceUID", "U"),
    (0x00082111, "DerivationDescription", "X"),
    (0x00083010, "IrradiationEventUID", "U"),
    (0x00100010, "PatientName", "X"),
    (0x00100020, "PatientID", "X"),
    (0x00100021, "IssuerOfPatientID", "X"),
    (0x00100030, "PatientBirthDate", "X"),
    (0x00100032, "PatientBirthTime", "X"),
    (0x00100040, "PatientSex", "X"),
    (0x00100050, "PatientInsurancePlanCodeSequence", "X"),
    (0x00101000, "OtherPatientIDs", "X"),
    (0x00101001, "OtherPatientNames", "X"),
    (0x00101002, "OtherPatientIDsSequence", "X"),
    (0x00101005, "PatientBirthName", "X"),
    (0x00101010, "PatientAge", "X"),
    (0x00101020, "PatientSize", "X"),
    (0x00101030, "PatientWeight", "X"),
    (0x00101040, "PatientAddress", "X"),
    (0x00101060, "PatientMotherBirthName", "X"),
    (0x00101080, "MilitaryRank", "X"),
    (0x00101081, "BranchOfService", "X"),
    (0x00101090, "MedicalRecordLocator", "X"),
    (0x00102000, "MedicalAlerts", "X"),
    (0x00102110, "Allergies", "X"),
    (0x00102150, "CountryOfResidence", "X"),
    (0x00102152, "RegionOfResidence", "X"),
    (0x00102154, "PatientTelephoneNumbers", "X"),
    (0x00102160, "EthnicGroup", "X"),
    (0x00102180, "Occupation", "X"),
    (0x001021A0, "SmokingStatus", "X"),
    (0x001021B0, "AdditionalPatientHistory", "X"),
    (0x001021C0, "PregnancyStatus", "X"),
    (0x001021F0, "PatientReligiousPreference", "X"),
    (0x00102203, "PatientSexNeutered", "X"),
    (0x00102297, "ResponsiblePerson", "X"),
    (0x00102299, "ResponsibleOrganization", "X"),
    (0x00104000, "PatientComments", "X"),
    (0x00181000, "DeviceSerialNumber", "X"),
    (0x00181002, "DeviceUID", "U"),
    (0x00181004, "PlateID", "X"),
    (0x00181005, "GeneratorID", "X"),
    (0x00181007, "CassetteID", "X"),
    (0x00181008, "GantryID", "X"),
    (0x00181030, "ProtocolName", "X"),
    (0x0018700A, "DetectorID", "X"),
    (0x0020000D, "StudyInstanceUID", "U"),
    (0x0020000E, "SeriesInstanceUID", "U"),
    (0x00200010, "StudyID", "X"),
    (0x00200052, "FrameOfReferenceUID", "U"),
    (0x00200200, "SynchronizationFrameOfReferenceUID", "U"),
    (0x00204000, "ImageComments", "X"),
    (0x00321032, "RequestingPhysician", "X"),
    (0x00321033, "RequestingService", "X"),
    (0x00321060, "RequestedProcedureDescription", "X"),
    (0x00380010, "AdmissionID", "X"),
    (0x00380300, "CurrentPatientLocation", "X"),
    (0x00380400, "PatientInstitutionResidence", "X"),
    (0x00400241, "PerformedStationAETitle", "X"),
    (0x00400242, "PerformedStationName", "X"),
    (0x00400243, "PerformedLocation", "X"),
    (0x00400244, "PerformedProcedureStepStartDate", "X"),
    (0x00400245, "PerformedProcedureStepStartTime", "X"),
    (0x00400253, "PerformedProcedureStepID", "X"),
    (0x00400254, "PerformedProcedureStepDescription", "X"),
    (0x00400275, "RequestAttributesSequence", "X"),
    (0x00401001, "RequestedProcedureID", "X"),
    (0x0040A124, "UID", "U"),
    (0x00880140, "StorageMediaFileSetUID", "U"),
    (0x00020003, "MediaStorageSOPInstanceUID", "U"),
)

#: UIDs that name a class or encoding, not an instance: kept.
_KEEP_UIDS = {"SOPClassUID", "MediaStorageSOPClassUID", "TransferSyntaxUID", "ReferencedSOPClassUID",
              "ImplementationClassUID", "CodingSchemeUID", "MappingResourceUID"}


def _salt(salt: str | None) -> str:
    """The de-identification salt: argument, env ``LAA_DEID_SALT``, a per-user random file, or
    (when that file cannot be written or read) a random salt of this process, with a warning."""
    if salt:
        return salt
    if env.get(env.DEID_SALT):
        return env.get(env.DEID_SALT)
    try:
        p = user_dir("config") / "deid_salt"
        if not p.is_file():
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(secrets.token_hex(16))
        return p.read_text().strip()
    except (OSError, UserFolderError) as e:
        global _SESSION_SALT
        if _SESSION_SALT is None:
            _SESSION_SALT = secrets.token_hex(16)
            log.warning("the de-identification salt could not be kept (%s); a random salt is used for "
                        "this session only, so pseudonyms will not match those of other sessions "
                        "(set LAA_DEID_SALT to a site salt to keep them stable)", e)
        return _SESSION_SALT


def pseudonym(value: str, salt: str | None = None, prefix: str = "anon-") -> str:
    """A stable pseudonymous id for ``value`` (e.g. a patient ID): ``anon-`` + 12 hex of salted SHA-256."""
    h = hashlib.sha256((_salt(salt) + "|" + str(value)).encode("utf-8")).hexdigest()
    return prefix + h[:12]


def replacement_uid(uid: str, salt: str | None = None) -> str:
    """A new DICOM UID derived from ``uid`` (same input, same output; not reversible)."""
    h = int(hashlib.sha256((_salt(salt) + "|uid|" + str(uid)).encode()).hexdigest()[:30], 16)
    return f"2.25.{h}"


_FREE_TEXT = ("Description", "Comments", "History", "Diagnoses")


def identifying_values(ds, free_text: bool = True) -> list[str]:
    """The text of every element ``deidentify_dataset`` would remove (names, IDs, ...), for checks.

    ``free_text=False`` leaves out descriptions and comments (they are removed too, but their
    words are not identities by themselves): what ``safe_description`` filters words with.
    """
    out = []
    for elem in _walk(ds):
        if _action(elem) in ("X", "U") and elem.value not in (None, "") and elem.VR != "SQ":
            if not free_text and elem.keyword.endswith(_FREE_TEXT):
                continue
            out.append(str(elem.value))
    return out


def _walk(ds):
    for elem in ds:
        yield elem
        if elem.VR == "SQ":
            for item in elem.value:
                yield from _walk(item)


_BY_TAG = {t: a for t, _k, a in HANDLED_TAGS}


def _action(elem) -> str | None:
    tag = int(elem.tag)
    if tag in _BY_TAG:
        return _BY_TAG[tag]
    if elem.tag.is_private:
        return "X"
    if elem.VR in ("PN", "DA", "DT", "TM"):
        return "X"
    if elem.VR == "UI" and elem.keyword not in _KEEP_UIDS:
        return "U"
    return None


def deidentify_dataset(ds, salt: str | None = None):
    """A de-identified copy of ``ds`` (pydicom.Dataset), after the PS3.15 basic profile.

    Removes the ``X`` attributes of ``HANDLED_TAGS`` and every PN/DA/DT/TM and private
    element (recursively in sequences), replaces instance UIDs with salted-hash UIDs,
    and sets ``PatientIdentityRemoved = YES`` and ``DeidentificationMethod``. The
    pseudonymous id of the patient is stored as ``PatientID`` (``pseudonym(PatientID)``).
    """
    import copy

    pid = str(ds.get("PatientID", "") or "") + "|" + str(ds.get("PatientName", "") or "")
    out = copy.deepcopy(ds)
    _clean(out, salt)
    if hasattr(out, "file_meta"):
        _clean(out.file_meta, salt)
    out.PatientIdentityRemoved = "YES"
    out.DeidentificationMethod = "LAA Studio basic profile (PS3.15 E.1)"
    out.PatientID = pseudonym(pid, salt)
    return out


def _clean(ds, salt):
    for elem in list(ds):
        act = _action(elem)
        if act == "X":
            del ds[elem.tag]
        elif act == "U":
            if elem.VM > 1:
                elem.value = [replacement_uid(v, salt) for v in elem.value]
            elif elem.value:
                elem.value = replacement_uid(elem.value, salt)
        elif elem.VR == "SQ":
            for item in elem.value:
                _clean(item, salt)


deidentify = deidentify_dataset

_SAFE_TEXT = re.compile(r"[^A-Za-z0-9 .,:;/()+%_\-]")


def safe_description(text: str | None, identifying: list[str] = ()) -> str | None:
    """A series description fit to store: no token of any identifying value, printable, <= 64 chars.

    ``identifying``: strings (patient name, IDs, institution ...) whose words are removed.
    Returns None for an empty result.
    """
    if not text:
        return None
    words = set()
    for v in identifying:
        words.update(w.lower() for w in re.split(r"[\s^,;:/\\]+", str(v)) if len(w) >= 2)
    kept = [w for w in str(text).split() if w.lower().strip(".,;:()") not in words]
    s = _SAFE_TEXT.sub("", " ".join(kept)).strip()[:64]
    return s or None

