"""laa_core.io.deid, function by function: what each promises (written against the survivors of a
mutation run, benchmarks/mutation_score.py)."""
from __future__ import annotations

import re

import pydicom
import pytest
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.sequence import Sequence

from laa_core.io import deid

UID_RE = re.compile(r"^2\.25\.[1-9][0-9]*$")


def _dataset():
    ds = Dataset()
    ds.PatientName = "Doe^Jane"
    ds.PatientID = "MRN-1"
    ds.PatientBirthDate = "19500101"
    ds.StudyTime = "101010"
    ds.AcquisitionDateTime = "20240101101010"
    ds.InstitutionName = "St Elsewhere"
    ds.StudyDescription = "Cardiac CTA Doe"
    ds.Modality = "CT"
    ds.SliceThickness = "0.6"
    ds.SOPClassUID = pydicom.uid.CTImageStorage
    ds.SOPInstanceUID = "1.2.3.4.5"
    ds.SeriesInstanceUID = "1.2.3.4.6"
    ds.ReferencedSOPClassUID = "1.2.840.10008.5.1.4.1.1.2"
    ds.SourceImageSequence = Sequence([Dataset()])
    ds.SourceImageSequence[0].ReferencedSOPInstanceUID = "1.2.3.4.7"
    ds.SourceImageSequence[0].ReferencedSOPClassUID = pydicom.uid.CTImageStorage
    inner = Dataset()
    inner.PersonName = "House^Gregory"                        # a PN nested two levels down
    ds.SourceImageSequence[0].add_new(0x0040A730, "SQ", Sequence([inner]))
    ds.add_new(0x00091010, "LO", "vendor note Jane")          # private
    ds.add_new(0x00200052, "UI", "1.2.3.4.8")                 # FrameOfReferenceUID
    ds.add_new(0x00080014, "UI", "")                          # an empty UID stays empty
    ds.file_meta = FileMetaDataset()
    ds.file_meta.MediaStorageSOPInstanceUID = "1.2.3.4.5"
    ds.file_meta.MediaStorageSOPClassUID = pydicom.uid.CTImageStorage
    ds.file_meta.TransferSyntaxUID = pydicom.uid.ExplicitVRLittleEndian
    return ds


def test_salt_argument_environment_and_per_user_file(monkeypatch, tmp_path):
    monkeypatch.setenv("LAA_STUDIO_HOME", str(tmp_path / "a"))
    monkeypatch.delenv("LAA_STUDIO_CONFIG_DIR", raising=False)
    monkeypatch.delenv("LAA_DEID_SALT", raising=False)
    first = deid.pseudonym("MRN-1")
    salt_file = tmp_path / "a" / "config" / "deid_salt"
    assert salt_file.is_file() and re.fullmatch(r"[0-9a-f]{32}", salt_file.read_text().strip())
    assert deid.pseudonym("MRN-1") == first == deid.pseudonym("MRN-1", salt_file.read_text().strip())
    monkeypatch.setenv("LAA_STUDIO_HOME", str(tmp_path / "b"))      # another user: another salt
    assert deid.pseudonym("MRN-1") != first
    monkeypatch.setenv("LAA_DEID_SALT", "site-salt")                # the site's shared salt wins
    assert deid.pseudonym("MRN-1") == deid.pseudonym("MRN-1", "site-salt")
    assert deid.pseudonym("MRN-1", "explicit") != deid.pseudonym("MRN-1")   # ... unless one is given


def test_an_unwritable_salt_file_gives_a_random_session_salt_not_a_public_one(monkeypatch, tmp_path, caplog):
    import hashlib

    home = tmp_path / "home"
    home.write_text("a file where the config folder would go")     # mkdir fails: OSError
    monkeypatch.setenv("LAA_STUDIO_HOME", str(home))
    monkeypatch.delenv("LAA_STUDIO_CONFIG_DIR", raising=False)
    monkeypatch.delenv("LAA_DEID_SALT", raising=False)
    monkeypatch.setattr(deid, "_SESSION_SALT", None)
    with caplog.at_level("WARNING", logger="laa_core.io.deid"):
        first = deid.pseudonym("MRN-1")
    assert "random salt" in caplog.text and "LAA_DEID_SALT" in caplog.text
    assert deid.pseudonym("MRN-1") == first                           # stable within the session
    assert deid.replacement_uid("1.2.3") == deid.replacement_uid("1.2.3")
    # not the hash of the ID with any salt a reader of the source could know
    for known in ("", "laa-studio-fallback-salt"):
        assert first != "anon-" + hashlib.sha256((known + "|MRN-1").encode()).hexdigest()[:12]
    monkeypatch.setattr(deid, "_SESSION_SALT", None)                 # another session: another salt
    assert deid.pseudonym("MRN-1") != first


def test_pseudonyms_and_uids_are_stable_salted_and_well_formed():
    p = deid.pseudonym("MRN-1", "s")
    assert re.fullmatch(r"anon-[0-9a-f]{12}", p)
    assert p == deid.pseudonym("MRN-1", "s") and p != deid.pseudonym("MRN-2", "s") != deid.pseudonym("MRN-1", "t")
    assert deid.pseudonym("x", "s", prefix="series-").startswith("series-")
    assert deid.pseudonym("x", "s", prefix="series-")[7:] == deid.pseudonym("x", "s")[5:]
    u = deid.replacement_uid("1.2.3", "s")
    assert UID_RE.match(u) and len(u) <= 64 and int(u[5:]) < 2 ** 120
    assert u == deid.replacement_uid("1.2.3", "s") != deid.replacement_uid("1.2.4", "s")
    assert u != deid.replacement_uid("1.2.3", "t")
    assert deid.replacement_uid("1.2.3", "s") != deid.pseudonym("1.2.3", "s")


def test_pseudonyms_and_uids_do_not_change_between_versions():
    """A project keeps the pseudonyms it was given: a series of the same patient imported after an
    update must get the same id (else it becomes a second patient), and replaced UIDs must still link
    the series of one study. Values computed once (salt "s"); a change here is a migration."""
    assert deid.pseudonym("MRN-1", "s") == "anon-313df878d0d7"
    assert deid.replacement_uid("1.2.3", "s") == "2.25.651675694774223807332648282059104362"


def test_deidentify_dataset_cleans_everything_recursively_and_keeps_the_input():
    ds = _dataset()
    before = str(ds)
    out = deid.deidentify_dataset(ds, salt="s")
    assert str(ds) == before                                         # the input is not touched
    text = str(out)
    for gone in ("Doe", "19500101", "101010", "20240101101010", "St Elsewhere", "Cardiac", "House",
                 "vendor note", "1.2.3.4.5", "1.2.3.4.6", "1.2.3.4.7", "1.2.3.4.8"):
        assert gone not in text, gone
    assert out.SOPInstanceUID == deid.replacement_uid("1.2.3.4.5", "s")
    assert out.file_meta.MediaStorageSOPInstanceUID == out.SOPInstanceUID   # still consistent
    assert out.SeriesInstanceUID == deid.replacement_uid("1.2.3.4.6", "s")
    item = out.SourceImageSequence[0]
    assert item.ReferencedSOPInstanceUID == deid.replacement_uid("1.2.3.4.7", "s")
    assert item.ReferencedSOPClassUID == pydicom.uid.CTImageStorage          # class UIDs are kept
    assert "PersonName" not in item[0x0040A730].value[0]
    assert out.SOPClassUID == ds.SOPClassUID and out.ReferencedSOPClassUID == ds.ReferencedSOPClassUID
    assert out.file_meta.TransferSyntaxUID == ds.file_meta.TransferSyntaxUID
    assert out.file_meta.MediaStorageSOPClassUID == ds.file_meta.MediaStorageSOPClassUID
    assert (out.Modality, out.SliceThickness) == ("CT", 0.6)                 # the rest is kept
    assert out.PatientIdentityRemoved == "YES" and "PS3.15" in out.DeidentificationMethod
    assert out.PatientID == deid.pseudonym("MRN-1|Doe^Jane", "s")
    assert out[0x00080014].value in ("", None)
    assert deid.deidentify is deid.deidentify_dataset


def test_multi_valued_uids_are_each_replaced():
    ds = Dataset()
    ds.add_new(0x00080016, "UI", pydicom.uid.CTImageStorage)
    ds.add_new(0x0020000E, "UI", "1.2.3")
    ds.add_new(0x00081155, "UI", ["1.2.5", "1.2.6"])          # ReferencedSOPInstanceUID, VM 2
    assert ds[0x00081155].VM == 2
    out = deid.deidentify_dataset(ds, salt="s")
    assert list(out[0x00081155].value) == [deid.replacement_uid("1.2.5", "s"), deid.replacement_uid("1.2.6", "s")]


def test_identifying_values_lists_what_is_removed():
    ds = _dataset()
    vals = deid.identifying_values(ds)
    for v in ("Doe^Jane", "MRN-1", "19500101", "101010", "St Elsewhere", "Cardiac CTA Doe", "House^Gregory",
              "vendor note Jane", "1.2.3.4.5", "1.2.3.4.7", "1.2.3.4.8"):
        assert v in vals, v
    for kept in ("CT", "0.6", pydicom.uid.CTImageStorage, ""):
        assert kept not in vals
    assert not any(v.startswith("[") for v in vals)                   # sequences are walked, not listed
    narrow = deid.identifying_values(ds, free_text=False)
    assert "Cardiac CTA Doe" not in narrow and "Doe^Jane" in narrow and "vendor note Jane" in narrow


def test_safe_description_drops_identifying_words_and_odd_characters():
    ident = ["Doe^Jane", "MRN-1", "St Elsewhere, Cardiology"]
    assert deid.safe_description("CTA DOE jane 0.6mm (Elsewhere)", ident) == "CTA 0.6mm"
    assert deid.safe_description("Doe, Jane:", ident) is None
    assert deid.safe_description("", ident) is None and deid.safe_description(None) is None
    assert deid.safe_description("CTA 75% <b>x</b> é", []) == "CTA 75% bx/b"
    assert deid.safe_description("J CTA", ["J^Doe"]) == "J CTA"        # one-letter words are no identity
    assert deid.safe_description("CTA Li Na 0.6mm", ["Li^Na"]) == "CTA 0.6mm"   # two-letter names are
    assert len(deid.safe_description("A" * 100)) == 64
    assert deid.safe_description("Calcium score 3/4", ident) == "Calcium score 3/4"


def test_catch_alls_remove_unlisted_names_dates_times_and_replace_unlisted_uids():
    """Elements no list names (a vendor's or a newer standard's) are still handled by their VR:
    every PN, DA, DT and TM removed, every instance UID replaced."""
    handled = {t for t, _k, _a in deid.HANDLED_TAGS}
    extra = {0x00181042: ("TM", "093000"),                 # ContrastBolusStartTime
             0x00181078: ("DT", "20230911093000"),         # RadiopharmaceuticalStartDateTime
             0x00181012: ("DA", "20230911"),               # DateOfSecondaryCapture
             0x00401010: ("PN", "Recipient^Rosalind"),     # NamesOfIntendedRecipientsOfResults
             0x00209161: ("UI", "1.2.826.0.1.99"),         # ConcatenationUID
             }
    assert not handled & set(extra)                        # really not in the explicit list
    ds = Dataset()
    for tag, (vr, value) in extra.items():
        ds.add_new(tag, vr, value)
    ds.add_new(0x00080016, "UI", pydicom.uid.CTImageStorage)
    out = deid.deidentify_dataset(ds, salt="s")
    for tag, (vr, value) in extra.items():
        if vr == "UI":
            assert out[tag].value == deid.replacement_uid(value, "s")
        else:
            assert tag not in out, f"{vr} element {tag:08X} kept"
    assert out.SOPClassUID == pydicom.uid.CTImageStorage
    assert "Rosalind" not in str(out) and set(deid.identifying_values(ds)) >= {"Recipient^Rosalind", "093000"}


def test_a_dataset_without_patient_fields_gets_the_empty_pseudonym():
    ds = Dataset()
    ds.Modality = "CT"
    out = deid.deidentify_dataset(ds, salt="s")
    assert out.PatientID == deid.pseudonym("|", "s") and out.PatientIdentityRemoved == "YES"
    assert out.DeidentificationMethod == "LAA Studio basic profile (PS3.15 E.1)"
