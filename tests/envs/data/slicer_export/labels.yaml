# curve name (or file name) -> vessel name; unlisted curves stay extra vessels
"Centerline curve (0)": right_common_femoral
"Centerline curve (1)": brachiocephalic_trunk
"Centerline curve (10)": left_common_iliac
"Centerline curve (11)": left_common_femoral
"Centerline curve (12)": aortic_arch
"Centerline curve (13)": right_subclavian
"Centerline curve (14)": left_subclavian
"Centerline curve (15)": left_subclavian
"Centerline curve (18)": descending_thoracic_aorta
"Centerline curve (21)": ascending_aorta
"Centerline curve (22)": right_internal_carotid
"Centerline curve (24)": left_internal_carotid
"Centerline curve (6)": left_external_iliac
"Centerline curve (7)": abdominal_aorta
"Centerline curve (8)": right_external_iliac
"Centerline curve (9)": right_common_iliac
