

junk